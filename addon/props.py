"""Settings the panel edits (``scene.hoi``, saved with the .blend) and the state of the running
background job (``window_manager.hoi_job``, runtime only)."""
from __future__ import annotations

import bpy
from bpy.props import (BoolProperty, EnumProperty, FloatProperty, IntProperty, IntVectorProperty,
                       PointerProperty, StringProperty)

RIGS = [("dexycb", "Multi-view (DexYCB-like)", "Cameras 0.5-1.2 m around the hand"),
        ("obman", "Single close view (ObMan-like)", "One camera close to the hand")]
SIDES = [("right", "Right", ""), ("left", "Left", ""), ("random", "Random", "")]


class HOI_PG_render(bpy.types.PropertyGroup):
    mode: EnumProperty(
        name="Mode",
        items=[("PLAN", "Plan and render", "Sample new scenes from these settings (hoi render; "
                "needs the toolkit's Python, set in the preferences)"),
               ("PLANNED", "Render planned folder", "Render a folder made by `hoi plan` "
                "(python -m render_jobs; works with Blender alone)")],
        default="PLAN")
    output_dir: StringProperty(name="Output folder", subtype="DIR_PATH",
                               description="Dataset folder to write (frames/, index.jsonl, ...)")
    planned_dir: StringProperty(name="Planned folder", subtype="DIR_PATH",
                                description="A folder written by `hoi plan JOB.toml --out DIR`")
    name: StringProperty(name="Name", default="blender")
    frames: IntProperty(name="Frames", default=4, min=1, soft_max=10000)
    seed: IntProperty(name="Seed", default=0, min=0)
    views: IntProperty(name="Cameras", default=4, min=1, max=64,
                       description="Cameras per frame (the job file's [scene] views)")
    rig: EnumProperty(name="Camera rig", items=RIGS, default="dexycb")
    width: IntProperty(name="Width", default=256, min=16, max=8192, subtype="PIXEL")
    height: IntProperty(name="Height", default=256, min=16, max=8192, subtype="PIXEL")
    samples: IntProperty(name="Samples", default=16, min=1, max=4096)
    denoise: BoolProperty(name="Denoise", default=True)
    clutter: IntVectorProperty(name="Clutter", size=2, default=(0, 2), min=0, max=10,
                               description="Distractor objects per frame (min, max)")
    side: EnumProperty(name="Hand", items=SIDES, default="right")
    categories: StringProperty(name="Objects", default="obman",
                               description="Comma-separated categories or groups (obman, unseen, all)")
    fast_grasp: BoolProperty(name="Fast grasps", default=True,
                             description="Fast grasp-synthesis settings ([grasp].fast in the job file)")
    grasp_candidates: IntProperty(name="Grasp candidates", default=4, min=1, max=64,
                                  description="Grasps synthesised per object; the best-ranked one is used")
    import_first: BoolProperty(name="Import first frame", default=True,
                               description="Import the first rendered frame's ground truth when done")


def _wrist_poll(self, obj):
    return obj.type in ("EMPTY", "ARMATURE")


# the panel's Method -> ``hoi reconstruct --method``
RECONSTRUCT_METHODS = {"IMAGE_ONLY": "image-only", "IHOI": "ihoi", "SVHO": "svho"}


class HOI_PG_reconstruct(bpy.types.PropertyGroup):
    method: EnumProperty(
        name="Method",
        items=[("IMAGE_ONLY", "Image only", "Hand and object from the photos and their cameras alone, with the "
                "shipped models: the hand is fitted to the photos, the object shaped from what the views see (best "
                "with several views)"),
               ("IHOI", "iHOI", "The object from one or more views, shaped around the hand fitted to the "
                "photos; works from a single photo"),
               ("SVHO", "SVHO", "Learned hand and object shapes around a known wrist: needs the wrist frame "
                "(the frame folder's annotated wrist, or the Wrist object for scene cameras)")],
        default="IMAGE_ONLY")
    source: EnumProperty(
        name="Input",
        items=[("FRAME", "Frame folder", "A rendered dataset frame (DIR/frames/000000)"),
               ("SCENE", "Scene cameras", "The scene's cameras that have a background image (the selected "
                "ones, else all visible), with the wrist frame of an empty or a hand armature (Wrist)")],
        default="FRAME")
    wrist: PointerProperty(name="Wrist", type=bpy.types.Object, poll=_wrist_poll,
                           description="The hand frame wTh: an empty at the wrist (x toward the middle finger, "
                                       "z dorsal) or a HOI hand armature. Empty: the active object, else the "
                                       "scene's only 'wrist frame (wTh)'. SVHO reconstructs around it; Image "
                                       "only and iHOI find the wrist in the photos and take only the hand "
                                       "side (left/right) from it")
    checkpoint: StringProperty(name="Checkpoint", subtype="FILE_PATH",
                               description="The model file, which depends on the Method: an SVHO checkpoint for "
                                           "SVHO, an iHOI checkpoint for iHOI (safetensors + JSON config). "
                                           "Empty: the shipped model")
    refine: BoolProperty(name="Refine Hand", default=True,
                         description="iHOI: after the object is found, adjust the fitted hand against it (less "
                                     "hand inside the object, fingers touching it). Off: keep the hand as "
                                     "fitted to the photos")
    prior: BoolProperty(name="Refine with Prior", default=False,
                        description="Image only: refine the object and the hand's articulation with the shipped "
                                    "G-HOP interaction prior (about 40 s more; right hands; measured: no gain yet "
                                    "at 2-4 views, see docs/ghop.md)")
    prior_category: StringProperty(name="Object Category", default="",
                                   description="Refine with Prior: the held object's category (e.g. mug, bottle, "
                                               "bowl); empty: unconditional")
    frame_dir: StringProperty(name="Frame folder", subtype="DIR_PATH",
                              description="A rendered frame folder (DIR/frames/000000); for Image only and "
                                          "iHOI also any folder of photos with cameras "
                                          "(views/NN/rgb.png + camera.json)")
    views: StringProperty(name="Views", default="0,1,2,3",
                          description="The views to use: comma-separated indices or view names "
                                      "(0,2,5 or 00,02,05), or all")
    out_dir: StringProperty(name="Result folder", subtype="DIR_PATH",
                            description="Where to write the result (empty: a folder beside the frame)")
    texture: BoolProperty(name="Bake Textures", default=False,
                          description="UV-unwrap the hand and object and bake colour textures from the views "
                                      "(hoi reconstruct --texture); imported as Image Texture materials")
    texture_size: IntProperty(name="Texture Size", default=1024, min=64, max=8192,
                              description="Texture width and height in texels")


class HOI_PG_settings(bpy.types.PropertyGroup):
    render: PointerProperty(type=HOI_PG_render)
    reconstruct: PointerProperty(type=HOI_PG_reconstruct)


class HOI_PG_job(bpy.types.PropertyGroup):
    running: BoolProperty(name="Running", default=False)
    kind: StringProperty(name="Job")
    progress: FloatProperty(name="Progress", default=0.0, min=0.0, max=1.0, subtype="FACTOR")
    message: StringProperty(name="Status")
    cancel_requested: BoolProperty(default=False)


CLASSES = (HOI_PG_render, HOI_PG_reconstruct, HOI_PG_settings, HOI_PG_job)


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.Scene.hoi = PointerProperty(type=HOI_PG_settings)
    bpy.types.WindowManager.hoi_job = PointerProperty(type=HOI_PG_job)


def unregister():
    del bpy.types.WindowManager.hoi_job
    del bpy.types.Scene.hoi
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
