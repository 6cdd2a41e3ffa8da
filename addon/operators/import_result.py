"""File > Import > Hand-Object Result, and drag & drop of ``result.json`` (FileHandler).

Accepts a result folder, its ``result.json``, or a rendered dataset frame folder (``scene.json`` +
``views/``) or that frame's ``scene.json`` / ``annotations.json`` (dropped or chosen), whose ground truth
is imported as a result without writing anything.
"""
from __future__ import annotations

import os
from pathlib import Path

import bpy
from bpy.props import BoolProperty, CollectionProperty, StringProperty
from bpy_extras.io_utils import ImportHelper, poll_file_object_drop

from .. import core, importer


def is_frame_dir(path: str) -> bool:
    return (os.path.isdir(path) and os.path.isfile(os.path.join(path, "scene.json"))
            and os.path.isdir(os.path.join(path, "views")))


#: files of a rendered frame folder whose drop (or choice in the file browser) imports that frame
FRAME_FILES = ("scene.json", "annotations.json")


def load(path: str):
    """A validated Result from a result folder / result.json / dataset frame folder, or a frame's
    ``scene.json`` / ``annotations.json`` (the frame they belong to)."""
    r = core.result()
    path = os.path.abspath(bpy.path.abspath(path))
    if not os.path.exists(path):
        raise r.ResultError(f"{path}: does not exist")
    if os.path.isfile(path) and os.path.basename(path) in FRAME_FILES:
        frame = os.path.dirname(path)
        if not is_frame_dir(frame):
            raise r.ResultError(f"{path}: not in a rendered frame folder (expected scene.json and views/ beside "
                                "it; a planned scene is rendered with `hoi render` first)")
        path = frame
    if is_frame_dir(path) and not os.path.isfile(os.path.join(path, "result.json")):
        res = r.from_frame(path)
        res.path = Path(path)
        return res
    return r.read_result(path)


def import_paths(context, paths, **options):
    """Import every path (all validated first); returns [(collection, messages)].

    Raises ``hoi_core.errors.InputError`` (scene untouched) when any path is not a valid result,
    and removes everything this call created when an import fails half-way.
    """
    results = [load(p) for p in paths]
    done = []
    created = []
    try:
        for res in results:
            tracker = importer._Created()
            created.append(tracker)
            done.append(importer.import_result(res, context, created=tracker, **options))
    except BaseException:
        for t in reversed(created):
            t.remove_all()
        raise
    return done


class HOI_OT_import_result(bpy.types.Operator, ImportHelper):
    """Import a hand-object result (meshes, hand rig, cameras with their images) as a collection"""

    bl_idname = "import_scene.hoi_result"
    bl_label = "Import Hand-Object Result"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json", options={"HIDDEN"})
    filepath: StringProperty(name="File Path", subtype="FILE_PATH", options={"SKIP_SAVE"})
    directory: StringProperty(subtype="DIR_PATH", options={"SKIP_SAVE", "HIDDEN"})
    files: CollectionProperty(type=bpy.types.OperatorFileListElement, options={"SKIP_SAVE", "HIDDEN"})

    set_resolution: BoolProperty(name="Set Render Resolution", default=True,
                                 description="Set the scene's render size from the first view")
    rig_hand: BoolProperty(name="Rig the Hand", default=True,
                           description="Build an armature with MANO's 16 joints and skin the hand to it")
    show_per_view: BoolProperty(name="Show Per-View Reconstructions", default=False)

    def _paths(self) -> list[str]:
        names = [f.name for f in self.files if f.name]
        if self.directory and names:
            return [os.path.join(self.directory, n) for n in names]
        if self.filepath:
            return [self.filepath]
        if self.directory:
            return [self.directory]
        return []

    def execute(self, context):
        paths = self._paths()
        if not paths:
            self.report({"ERROR"}, "No result given: choose a result folder or its result.json")
            return {"CANCELLED"}
        for p in paths:
            if os.path.isfile(p) and not p.lower().endswith(".json"):
                self.report({"ERROR"}, f"{p}: not a result (expected a result folder or result.json)")
                return {"CANCELLED"}
        try:
            done = import_paths(context, paths, set_resolution=self.set_resolution,
                                rig_hand=self.rig_hand, show_per_view=self.show_per_view)
        except core.result().InputError as e:  # ResultError too: a bad file, scene untouched
            self.report({"ERROR"}, f"Import failed: {e}")
            return {"CANCELLED"}
        except Exception as e:  # a bug or a bpy failure: everything created was removed again
            self.report({"ERROR"}, f"Import failed ({type(e).__name__}): {e}")
            return {"CANCELLED"}
        for coll, messages in done:
            self.report({"INFO"}, f"Imported {coll.name}: " + "; ".join(messages or ["ok"]))
        return {"FINISHED"}

    def invoke(self, context, event):
        if self.filepath or self.files:  # drag & drop gives the path: no file browser
            return self.execute(context)
        return ImportHelper.invoke(self, context, event)

    def draw(self, context):
        col = self.layout.column()
        col.prop(self, "set_resolution")
        col.prop(self, "rig_hand")
        col.prop(self, "show_per_view")


class HOI_FH_result(bpy.types.FileHandler):
    bl_idname = "HOI_FH_result"
    bl_label = "Hand-Object Result"
    bl_import_operator = "import_scene.hoi_result"
    bl_file_extensions = ".json"

    @classmethod
    def poll_drop(cls, context):
        return poll_file_object_drop(context)


def menu_import(self, context):
    self.layout.operator(HOI_OT_import_result.bl_idname, text="Hand-Object Result (.json)")


CLASSES = (HOI_OT_import_result, HOI_FH_result)


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.TOPBAR_MT_file_import.append(menu_import)


def unregister():
    bpy.types.TOPBAR_MT_file_import.remove(menu_import)
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
