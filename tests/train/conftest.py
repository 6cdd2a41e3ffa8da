"""A tiny rendered dataset in the documented layout (docs/dataset-format.md), made analytically:

the "hand" is a sphere and the "object" a box beside it, both in the hand frame; each frame has its own
wTh, 4 cameras looking at the grid centre (OpenCV convention), ray-cast RGB and mask images, the world
meshes as PLY, and ``sdf_32.npz`` TSDFs on the hand-frame grid. Then tiny autoencoders and a tiny SVHO
model are trained on it once per session through the real trainers.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from hoi_core.geometry.transforms import look_at_cTw, rodrigues  # noqa: F401  (look_at_cTw: used by tests)

RES = 32
SIZE = 96
N_VIEWS = 4
TRUNC = 0.02


def rot(axis, ang):
    """Rotation by ``ang`` radians about ``axis``."""
    return rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * ang)




def shapes_for(i: int):
    rng = np.random.default_rng(100 + i)
    sphere = (np.array([0.03, -0.02, 0.0]) + rng.uniform(-0.01, 0.01, 3), 0.055 + 0.01 * rng.random())
    box = (np.array([0.12, 0.04, -0.06]) + rng.uniform(-0.01, 0.01, 3), np.array([0.05, 0.04, 0.06]) * (0.8 + 0.4 * rng.random()))
    return sphere, box


def tsdf_grid(sphere, box):
    from hoi_core.geometry.grid import hand_grid
    p = hand_grid(RES).points(flat=True)
    sd = np.linalg.norm(p - sphere[0], axis=1) - sphere[1]
    q = np.abs(p - box[0]) - box[1]
    bd = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
    f = lambda a: np.clip(a, -TRUNC, TRUNC).reshape(RES, RES, RES).astype(np.float32)
    return f(sd), f(bd)


def raycast(sphere, box, K, cTh):
    """Depth-ordered hit of sphere (label 1) and box (label 2) for every pixel centre."""
    hTc = np.linalg.inv(cTh)
    u, v = np.meshgrid(np.arange(SIZE) + 0.5, np.arange(SIZE) + 0.5)
    d_c = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1).reshape(-1, 3)
    d = d_c @ hTc[:3, :3].T
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    o = hTc[:3, 3]
    c, r = sphere
    oc = o - c
    b = d @ oc
    disc = b * b - (oc @ oc - r * r)
    t_s = np.where(disc > 0, -b - np.sqrt(np.maximum(disc, 0)), np.inf)
    lo, hi = box[0] - box[1], box[0] + box[1]
    with np.errstate(divide="ignore", invalid="ignore"):
        t1, t2 = (lo - o) / d, (hi - o) / d
    tmin, tmax = np.minimum(t1, t2).max(1), np.maximum(t1, t2).min(1)
    t_b = np.where((tmax >= tmin) & (tmax > 0), tmin, np.inf)
    label = np.zeros(len(d), np.uint8)
    label[(t_s < t_b) & np.isfinite(t_s)] = 1
    label[(t_b <= t_s) & np.isfinite(t_b)] = 2
    return label.reshape(SIZE, SIZE)


def write_ply(path: Path, v, f):
    import trimesh
    path.parent.mkdir(parents=True, exist_ok=True)
    trimesh.Trimesh(v, f, process=False).export(path, encoding="binary")


def make_dataset(root: Path, n_frames: int = 4) -> Path:
    import trimesh
    from PIL import Image

    (root / "frames").mkdir(parents=True)
    lines = []
    for i in range(n_frames):
        fid = f"{i:06d}"
        fd = root / "frames" / fid
        sphere, box = shapes_for(i)
        wTh = np.eye(4)
        wTh[:3, :3] = rot([0.3, 1.0, 0.2], 0.7 * i)
        wTh[:3, 3] = [0.1 * i, -0.05, 0.8]
        hs, bs = tsdf_grid(sphere, box)
        fd.mkdir()
        np.savez(fd / f"sdf_{RES}.npz", hand=hs, object=bs, res=RES, center=np.array([0.06, 0.0, -0.03]),
                 side=0.32, trunc=TRUNC)
        sm = trimesh.creation.icosphere(3, sphere[1])
        sm.apply_translation(sphere[0])
        bm = trimesh.creation.box(extents=2 * box[1])
        bm.apply_translation(box[0])
        for name, m in (("hand", sm), ("object", bm)):
            vw = m.vertices @ wTh[:3, :3].T + wTh[:3, 3]
            write_ply(fd / "meshes" / f"{name}.ply", vw, m.faces)
        ann = {"hand": {"wTh": wTh.tolist(), "side": "right", "hand_pose": [0.0] * 45, "betas": [0.0] * 10,
                        "joints3d_world": [wTh[:3, 3].tolist()] * 21}}
        (fd / "annotations.json").write_text(json.dumps(ann))
        (fd / "scene.json").write_text(json.dumps({"id": fid, "hand": {"side": "right", "wTh": wTh.tolist()}}))
        centre_w = wTh[:3, :3] @ np.array([0.06, 0.0, -0.03]) + wTh[:3, 3]
        for vi in range(N_VIEWS):
            ang = 2 * np.pi * vi / N_VIEWS + 0.3 * i
            eye = centre_w + 0.55 * np.array([np.cos(ang), np.sin(ang), 0.35 + 0.1 * vi])
            cTw = look_at_cTw(eye, centre_w)
            K = np.array([[110.0, 0, SIZE / 2], [0, 110.0, SIZE / 2], [0, 0, 1]])
            lab = raycast(sphere, box, K, cTw @ wTh)
            rgb = np.zeros((SIZE, SIZE, 3), np.uint8)
            rgb[:] = (40 + 10 * vi, 60, 50)
            rgb[lab == 1] = (220, 170, 140)
            rgb[lab == 2] = (40, 80, 210)
            vd = fd / "views" / f"{vi:02d}"
            vd.mkdir(parents=True)
            Image.fromarray(rgb).save(vd / "rgb.png")
            Image.fromarray(lab).save(vd / "mask.png")
            (vd / "camera.json").write_text(json.dumps({"K": K.tolist(), "cTw": cTw.tolist(), "width": SIZE,
                                                        "height": SIZE, "name": f"{vi:02d}"}))
        lines.append(json.dumps({"id": fid, "split": "test" if i == n_frames - 1 else "train", "views": N_VIEWS}))
    (root / "index.jsonl").write_text("\n".join(lines) + "\n")
    return root


@pytest.fixture(scope="session")
def fake_dataset(tmp_path_factory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("ds") / "dataset")


@pytest.fixture(scope="session")
def trained(fake_dataset, tmp_path_factory):
    """Tiny AEs (hand, object) and a tiny SVHO trained on the fake dataset through the real trainers."""

    from hoi_core.train.ae import train_ae
    from hoi_core.train.svho import train_svho
    runs = tmp_path_factory.mktemp("runs")
    out = {}
    for part in ("hand", "object"):
        r = train_ae(fake_dataset, part, runs / f"ae_{part}", preset="tiny", steps=80, batch=3, lr=3e-3,
                     seed=1, split="all", ckpt_every=40, log_every=40, device="cpu", quiet=True)
        out[f"ae_{part}"] = Path(r["checkpoint"])
    r = train_svho(fake_dataset, out["ae_hand"], out["ae_object"], runs / "svho", preset="tiny", steps=100,
                   batch=4, lr=3e-3, seed=2, split="all", ckpt_every=15, log_every=15, device="cpu", quiet=True)
    out["svho"] = Path(r["checkpoint"])
    out["runs"] = runs
    return out


@pytest.fixture(autouse=True, scope="session")
def _torch_one_thread():
    """One torch thread per test process (2 shared cores; oversubscription makes small ops far slower)."""
    import torch
    torch.set_num_threads(1)
