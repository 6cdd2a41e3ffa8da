"""Render docs/img/addon_import.png: a generated result imported with the add-on (Cycles, CPU).

``python tools/addon_picture.py [--out docs/img/addon_import.png]``. The result is the built-in hand
in the "power" preset around a cylinder, with three cameras; it is imported through
``bpy.ops.import_scene.hoi_result`` exactly as an artist would, then rendered from a fourth view.
"""
from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def cylinder(radius, height, n=48):
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    ring = np.stack([np.cos(ang) * radius, np.sin(ang) * radius], 1)
    v = np.concatenate([np.c_[ring, np.full(n, -height / 2)], np.c_[ring, np.full(n, height / 2)],
                        [[0, 0, -height / 2], [0, 0, height / 2]]])
    f = []
    for i in range(n):
        j = (i + 1) % n
        f += [[i, j, n + j], [i, n + j, n + i], [2 * n, j, i], [2 * n + 1, n + i, n + j]]
    return v, np.array(f)


def make(tmp: Path) -> Path:
    from hoi_core import result as R
    from hoi_core.geometry.transforms import look_at_cTw
    from hoi_core.hand import numpy_hand, poses

    arrays = numpy_hand.builtin_arrays("right")
    go = np.array([0.0, 0.0, 0.0])
    hp = poses.preset("power", "right")
    v, j = numpy_hand.forward_numpy(arrays, go, hp, np.zeros(10), np.zeros(3))
    wTh = np.eye(4)
    wTh[:3, 3] = j[0]
    # cylinder along the hand's y axis (across the palm), under the palm
    palm = j[[0, 5, 9, 13, 17]].mean(0) + np.array([0.0, 0.0, -0.035])
    cv, cf = cylinder(0.03, 0.16)
    cv = cv[:, [0, 2, 1]] + palm
    vt = R.View("00", 320, 240, [[300, 0, 160], [0, 300, 120], [0, 0, 1]],
                np.eye(4), None)
    res = R.Result(wTh=wTh, hand=R.Mesh(v, arrays["faces"]).transformed(np.linalg.inv(wTh)),
                   object=R.Mesh(cv, cf).transformed(np.linalg.inv(wTh)), id="power-grasp",
                   hand_params={"model": "builtin", "global_orient": go.tolist(), "hand_pose": hp.tolist(),
                                "betas": [0.0] * 10, "transl": [0.0] * 3},
                   joints_w=j, object_category="cylinder",
                   object_material={"base_color": [0.2, 0.45, 0.8], "roughness": 0.35},
                   views=[], source={"kind": "example"})
    for i, a in enumerate((0.3, 2.4, 4.2)):
        eye = j[0] + np.array([0.45 * math.cos(a), 0.45 * math.sin(a), 0.25])
        T = look_at_cTw(eye, j[9])
        res.views.append(R.View(f"{i:02d}", 320, 240, vt.K, T, None))
    return R.write_result(res, tmp / "power")


def main(argv=None):
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", default=str(ROOT / "docs" / "img" / "addon_import.png"))
    args = ap.parse_args(argv)
    tmp = Path(tempfile.mkdtemp(prefix="hoi-pic-"))
    os.environ.setdefault("BLENDER_USER_RESOURCES", str(tmp / "user"))
    import bpy
    import mathutils

    import addon

    out = make(tmp)
    bpy.ops.wm.read_factory_settings(use_empty=True)
    addon.register()
    assert bpy.ops.import_scene.hoi_result(filepath=str(out), set_resolution=False) == {"FINISHED"}
    scene = bpy.context.scene
    # a floor, a light and a view camera
    me = bpy.data.meshes.new("floor")
    me.from_pydata([(-2, -2, -0.08), (2, -2, -0.08), (2, 2, -0.08), (-2, 2, -0.08)], [], [(0, 1, 2, 3)])
    floor = bpy.data.objects.new("floor", me)
    scene.collection.objects.link(floor)
    fm = bpy.data.materials.new("floor")
    fm.diffuse_color = (0.25, 0.25, 0.27, 1.0)
    if fm.node_tree is None:
        fm.use_nodes = True
    next(n for n in fm.node_tree.nodes if n.type == "BSDF_PRINCIPLED").inputs["Base Color"].default_value = (0.25, 0.25, 0.27, 1)
    me.materials.append(fm)
    light = bpy.data.objects.new("key", bpy.data.lights.new("key", "AREA"))
    light.data.energy, light.data.size = 40.0, 0.5
    light.location = (0.3, -0.4, 0.7)
    light.rotation_euler = (math.radians(35), 0, math.radians(30))
    scene.collection.objects.link(light)
    scene.world = bpy.data.worlds.new("w")
    scene.world.color = (0.05, 0.055, 0.07)
    cam = bpy.data.objects.new("shot", bpy.data.cameras.new("shot"))
    scene.collection.objects.link(cam)
    cam.location = (0.20, -0.26, 0.17)
    direction = mathutils.Vector((0.075, 0.0, -0.025)) - cam.location
    cam.rotation_euler = direction.to_track_quat("-Z", "Y").to_euler()
    cam.data.lens = 32
    scene.camera = cam
    r = scene.render
    r.engine = "CYCLES"
    scene.cycles.device = "CPU"
    scene.cycles.samples = 24
    scene.cycles.use_denoising = True
    r.resolution_x, r.resolution_y, r.resolution_percentage = 560, 360, 100
    r.image_settings.file_format = "PNG"
    r.image_settings.color_mode = "RGB"
    r.filepath = args.out
    bpy.ops.render.render(write_still=True)
    addon.unregister()
    print(args.out, os.path.getsize(args.out), "bytes")


if __name__ == "__main__":
    main()
