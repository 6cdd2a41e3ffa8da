"""Import Result folders into one .blend through the add-on, and render a preview of each.

``python -m render_jobs.preview ITEMS.json`` where ITEMS.json is
``{"items": [[label, result_dir], ...], "blend": path, "preview_dir": dir}``. Every result is imported
with the add-on's importer (one collection each); the preview of a result is a Workbench render of
that collection alone from a close-up camera on the wrist, seen from the side of the first
result's first camera (Cycles, 16 spp). Writes ``previews.json``
({label: png}) beside ITEMS.json and saves the .blend (to a temporary name, then moved into place).
Used by ``hoi demo``; needs a repository checkout (the add-on is imported from ``addon/``).
"""
from __future__ import annotations

import os
import sys
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[1]


class ItemsError(ValueError):
    """ITEMS.json cannot be read (the message names the file)."""


def _exclude(view_layer, coll, excluded: bool) -> None:
    stack = [view_layer.layer_collection]
    while stack:
        lc = stack.pop()
        if lc.collection == coll:
            lc.exclude = excluded
            return
        stack.extend(lc.children)


def _objects(coll) -> list:
    """Every object in ``coll`` and its child collections. (``Collection.all_objects`` is avoided:
    right after an import its cache can hold freed objects in bpy 5.0.1, which segfaults.)"""
    out, stack = [], [coll]
    while stack:
        c = stack.pop()
        out.extend(c.objects)
        stack.extend(c.children)
    return out


def _close_up_camera(scene, view_cam, coll, distance: float = 0.4):
    """A preview camera looking at the wrist from view 0's side, ``distance`` metres away (50 mm lens,
    36 mm sensor: ~0.29 m across at the wrist), so hand and object fill the preview."""
    import bpy
    import mathutils

    wrist = next((o for o in _objects(coll) if o.get("hoi_part") == "wTh" or o.name.startswith("wrist frame")), None)
    if wrist is None:
        return view_cam
    target = wrist.matrix_world.translation
    direction = (target - view_cam.matrix_world.translation).normalized()
    data = bpy.data.cameras.new("HOI preview")
    data.lens, data.sensor_width, data.sensor_fit = 50.0, 36.0, "HORIZONTAL"
    data.clip_start, data.clip_end = 0.01, 100.0
    cam = bpy.data.objects.new("HOI preview", data)
    scene.collection.objects.link(cam)
    cam.location = target - direction * distance
    cam.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
    scene.render.resolution_x = scene.render.resolution_y = 256
    scene.render.pixel_aspect_x = scene.render.pixel_aspect_y = 1.0
    return cam


def main(argv: list[str]) -> int:
    if len(argv) != 1:
        print("usage: python -m render_jobs.preview ITEMS.json", file=sys.stderr)
        return 2
    spec_path = Path(argv[0])
    if str(REPO_ROOT) not in sys.path:
        sys.path.insert(0, str(REPO_ROOT))
    from hoi_core.data.format import read_json   # standard library only

    try:
        spec = read_json(spec_path, "the results to import", error=ItemsError, want_object=True)
    except ItemsError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    import bpy

    import addon
    from addon import importer

    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon.register()
    scene = bpy.context.scene
    colls = []
    for label, path in spec["items"]:
        coll, _ = importer.import_result(path, bpy.context, set_resolution=(not colls))
        coll["hoi_label"] = label
        colls.append((label, coll))
    cam = next((o for o in _objects(colls[0][1]) if o.type == "CAMERA"), None)
    if cam is None:
        print(f"{spec['items'][0][1]}: the first result has no camera to preview through", file=sys.stderr)
        return 1
    scene.camera = _close_up_camera(scene, cam, colls[0][1])
    # Cycles (CPU): Workbench needs an OpenGL context that headless machines may lack
    scene.render.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 16
    scene.cycles.use_denoising = False
    scene.cycles.seed = 0
    if scene.world is None:
        scene.world = bpy.data.worlds.new("HOI preview world")
    scene.world.color = (0.8, 0.8, 0.82)
    sun = bpy.data.objects.new("HOI preview sun", bpy.data.lights.new("HOI preview sun", "SUN"))
    sun.data.energy = 3.0
    sun.matrix_world = cam.matrix_world  # light from the viewer's side
    scene.collection.objects.link(sun)
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    out_dir = Path(spec["preview_dir"])
    previews = {}
    for i, (label, coll) in enumerate(colls):
        for _, other in colls:
            _exclude(bpy.context.view_layer, other, other != coll)
        # cameras live in the first collection: keep them, but render only this result's meshes
        if coll != colls[0][1]:
            _exclude(bpy.context.view_layer, colls[0][1], False)
            for o in _objects(colls[0][1]):
                o.hide_render = o.type == "MESH" or o.type == "ARMATURE"
        else:
            for o in _objects(colls[0][1]):
                o.hide_render = False
        png = out_dir / f"preview_{i:02d}.png"
        scene.render.filepath = str(png)
        bpy.ops.render.render(write_still=True)
        previews[label] = str(png)
    for _, c in colls:
        _exclude(bpy.context.view_layer, c, False)
    for o in _objects(colls[0][1]):
        o.hide_render = False
    blend = Path(spec["blend"])
    from hoi_core import atomic

    def save(tmp):
        os.unlink(tmp)  # Blender keeps a backup (<name>1) of a file it overwrites: let it overwrite none
        bpy.ops.wm.save_as_mainfile(filepath=tmp, check_existing=False, copy=True)

    atomic.write_with(blend, save)
    atomic.write_json(spec_path.with_name("previews.json"), previews, indent=2, newline=False)
    addon.unregister()
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
