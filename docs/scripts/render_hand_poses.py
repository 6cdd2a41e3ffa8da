"""Render the built-in hand's preset poses and shapes for docs/hand.md (bpy Workbench).

    BLENDER_USER_RESOURCES=$PWD/.tmp/blender_user .venv/bin/python docs/scripts/render_hand_poses.py

Writes docs/img/hand_poses_{0,1}.png (each preset from the back, the palm and the side),
docs/img/hand_shapes.png (betas), with numpy_hand only (no torch), like the add-on; and
docs/img/hand_field_fit.png (G-HOP skeletal field -> pose round trip; this part uses torch).
"""
from __future__ import annotations

import os
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
os.environ.setdefault("BLENDER_USER_RESOURCES", str(ROOT / ".tmp" / "blender_user"))
os.environ.setdefault("XDG_CACHE_HOME", str(ROOT / ".tmp" / "cache"))

import bpy  # noqa: E402
from mathutils import Vector  # noqa: E402
from PIL import Image, ImageDraw  # noqa: E402

from hoi_core.hand import numpy_hand, poses  # noqa: E402

W, H = 300, 240


def _scene():
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    sc.render.engine = "BLENDER_WORKBENCH"
    sc.render.resolution_x, sc.render.resolution_y = W, H
    sc.render.film_transparent = False
    sh = sc.display.shading
    sh.light = "STUDIO"
    sh.color_type = "SINGLE"
    sh.single_color = (0.85, 0.62, 0.50)
    sh.show_cavity = True
    sc.world = bpy.data.worlds.new("w")
    sc.world.color = (1.0, 1.0, 1.0)
    sc.view_settings.view_transform = "Standard"
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    sc.collection.objects.link(cam)
    sc.camera = cam
    cam.data.lens = 50
    return sc, cam


def _mesh(sc, v, f):
    me = bpy.data.meshes.new("hand")
    me.from_pydata(v.tolist(), [], f.tolist())
    me.shade_smooth()
    ob = bpy.data.objects.new("hand", me)
    sc.collection.objects.link(ob)
    return ob


def _look(cam, eye, target):
    cam.location = Vector(eye)
    d = Vector(target) - Vector(eye)
    cam.rotation_euler = d.to_track_quat("-Z", "Y").to_euler()


def render(v, f, eye_dirs, out_dir, tag):
    sc, cam = _scene()
    ob = _mesh(sc, v, f)
    c = v.mean(0)
    ext = np.linalg.norm(v - c, axis=1).max()
    ims = []
    for k, d in enumerate(eye_dirs):
        d = np.asarray(d, float) / np.linalg.norm(d)
        _look(cam, c + d * ext * 3.6, c)
        sc.render.filepath = str(out_dir / f"{tag}_{k}.png")
        bpy.ops.render.render(write_still=True)
        ims.append(Image.open(sc.render.filepath).convert("RGB"))
    bpy.data.objects.remove(ob)
    return ims


def grid(rows, labels, path):
    n_cols = len(rows[0])
    out = Image.new("RGB", (W * n_cols, (H + 18) * len(rows)), "white")
    dr = ImageDraw.Draw(out)
    for r, (ims, lab) in enumerate(zip(rows, labels)):
        for c, im in enumerate(ims):
            out.paste(im, (c * W, r * (H + 18) + 18))
        dr.text((6, r * (H + 18) + 3), lab, fill=(0, 0, 0))
    out = out.quantize(colors=96, method=Image.Quantize.MEDIANCUT)
    out.save(path, optimize=True)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KB)")


def main():
    arr = numpy_hand.builtin_arrays("right")
    img = ROOT / "docs" / "img"
    img.mkdir(parents=True, exist_ok=True)
    views = [(0.3, 0.5, 1.0), (0.2, 0.4, -1.0), (0.0, 1.0, 0.05)]  # back, palm, thumb side
    with tempfile.TemporaryDirectory() as td:
        td = Path(td)
        rows, labels = [], []
        for name, pose in poses.PRESETS.items():
            v, _ = numpy_hand.forward_numpy(arr, hand_pose=pose)
            rows.append(render(v, arr["faces"], views, td, name))
            labels.append(f"{name}  (back | palm | thumb side)")
        # two rows per image keeps each PNG small
        for i in range(0, len(rows), 3):
            grid(rows[i:i + 3], labels[i:i + 3], img / f"hand_poses_{i // 3}.png")
        rows, labels = [], []
        for k, lab in [(0, "size"), (1, "palm width"), (3, "finger length"), (8, "finger girth")]:
            ims = []
            for s in (-3.0, 3.0):
                b = np.zeros(10)
                b[k] = s
                v, _ = numpy_hand.forward_numpy(arr, betas=b, hand_pose=poses.PRESETS["flat"])
                ims += render(v, arr["faces"], [(0.0, 0.0, 1.0)], td, f"b{k}{s}")
            rows.append(ims)
            labels.append(f"beta[{k}] {lab}: -3 | +3 (same camera distance per image)")
        grid(rows, labels, img / "hand_shapes.png")


def field_fit_figure(path, n=3, seed=4, res=32):
    """Random poses in the limits -> skeletal field -> fitted pose; skeletons drawn in xy."""
    import torch

    from hoi_core.geometry.grid import hand_grid
    from hoi_core.hand import HandModel, limits
    from hoi_core.hand.skeletal import field_joints, fit_pose_to_field, skeletal_field
    m = HandModel.builtin()
    g = hand_grid(res)
    hp = torch.tensor(limits.sample_pose(np.random.default_rng(seed), n), dtype=torch.float32)
    out = m(hand_pose=hp)
    F = skeletal_field(field_joints(m, out), g)
    fit = fit_pose_to_field(F, g, m)
    gt = out.joints.double().numpy()
    fj = fit.joints.numpy()
    err = np.linalg.norm(gt - fj, axis=-1).max(1) * 1e3
    S = 300
    panel = Image.new("RGB", (S * n, S + 20), "white")
    dr = ImageDraw.Draw(panel)
    lo = np.asarray(g.lower)
    bones = [(0, 1), (1, 2), (2, 3), (3, 4)] + [(0, 5 + 4 * f) for f in range(4)] + \
        [(5 + 4 * f + k, 6 + 4 * f + k) for f in range(4) for k in range(3)]
    for i in range(n):
        # background: nearest-joint distance (sqrt of the min over channels) on the xy slice
        # through the wrist, as grey levels
        kz = int(np.clip(round((0.0 - g.origin[2]) / g.voxel), 0, res - 1))
        d = np.sqrt(F[i, :, :, :, kz].min(0).values.detach().numpy())
        im = Image.fromarray((255 * (1 - np.clip(d / 0.08, 0, 1)) ** 2).astype(np.uint8).T[::-1])
        panel.paste(im.resize((S, S), Image.NEAREST).convert("RGB"), (i * S, 20))

        def px(p):
            u = (p[0] - lo[0]) / g.side * S + i * S
            v = S - (p[1] - lo[1]) / g.side * S + 20
            return u, v
        for jt, col, w in ((gt[i], (0, 160, 0), 5), (fj[i], (220, 0, 0), 2)):
            for a, b in bones:
                dr.line([px(jt[a]), px(jt[b])], fill=col, width=w)
        dr.text((i * S + 6, 4), f"pose {i}: max joint error {err[i]:.2f} mm", fill=(0, 0, 0))
    panel = panel.quantize(colors=64)
    panel.save(path, optimize=True)
    print(f"wrote {path} ({path.stat().st_size / 1024:.0f} KB); max errors mm: {np.round(err, 3)}")


if __name__ == "__main__":
    main()
    field_fit_figure(ROOT / "docs" / "img" / "hand_field_fit.png")
