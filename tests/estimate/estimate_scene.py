"""A synthetic hand + object pair seen by 8 synthetic OpenCV cameras, labels and depth by ray casting.

The hand is the built-in right hand (flat pose) in its hand frame; the object is a box held under the
palm (the palm faces -z in frame h); ``wTh`` is an arbitrary rigid transform, so every test goes
through the hand → world → camera chain.
"""
from __future__ import annotations

import numpy as np
import pytest

from hoi_core.geometry.transforms import look_at_cTw, rodrigues  # noqa: F401  (look_at_cTw: used by tests)

SIZE = 160
N_VIEWS = 8


def rot(axis, ang):
    """Rotation by ``ang`` radians about ``axis``."""
    return rodrigues(np.asarray(axis, float) / np.linalg.norm(axis) * ang)




def apply(T, p):
    return np.asarray(p, float) @ T[:3, :3].T + T[:3, 3]


def cameras(target_w, n=N_VIEWS, dist=0.6, size=SIZE, hfov=40.0, seed=0):
    from hoi_core.geometry.camera import intrinsics_from_fov

    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        az = 2 * np.pi * (i + rng.uniform(-0.2, 0.2)) / n
        el = np.radians(rng.uniform(10, 60) if i % 2 == 0 else rng.uniform(-30, 10))
        eye = target_w + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        out.append({"K": intrinsics_from_fov(size, size, hfov), "cTw": look_at_cTw(eye, target_w),
                    "width": size, "height": size})
    return out


@pytest.fixture(scope="session")
def hoi_scene():
    return make_scene()


def make_scene():
    import trimesh

    from hoi_core.estimate.raycast import Raycaster
    from hoi_core.geometry.grid import hand_grid
    from hoi_core.geometry.sdf import inside_mask
    from hoi_core.hand.frames import mTh
    from hoi_core.hand.numpy_hand import builtin_arrays, forward_numpy

    arr = builtin_arrays("right")
    v = np.asarray(forward_numpy(arr, hand_pose=np.zeros((1, 45)), betas=np.zeros((1, 10)))[0]).reshape(-1, 3)
    hTm = np.linalg.inv(mTh(arr, np.zeros((1, 10)))[0])
    hand_h = (apply(hTm, v), np.asarray(arr["faces"], np.int64))
    box = trimesh.creation.box(extents=(0.06, 0.05, 0.07))
    obj_h = (np.asarray(box.vertices) + np.array([0.07, 0.0, -0.085]), np.asarray(box.faces, np.int64))

    wTh = np.eye(4)
    wTh[:3, :3] = rot([0.3, -0.5, 0.8], 1.1)
    wTh[:3, 3] = [0.1, -0.2, 0.3]
    hand_w = (apply(wTh, hand_h[0]), hand_h[1])
    obj_w = (apply(wTh, obj_h[0]), obj_h[1])
    cams = cameras(apply(wTh, np.array([[0.06, 0.0, -0.05]]))[0])
    rc = Raycaster([(hand_w[0], hand_w[1], 1), (obj_w[0], obj_w[1], 2)])
    rh = Raycaster([(hand_w[0], hand_w[1], 1)])
    labels, depth, hand_depth = [], [], []
    for c in cams:
        lab, dep = rc.render(c["K"], c["cTw"], c["width"], c["height"])
        labels.append(lab)
        depth.append(dep)
        hand_depth.append(rh.render(c["K"], c["cTw"], c["width"], c["height"])[1])
    grid = hand_grid(64)
    P = grid.points(flat=True)
    obj_in = inside_mask(obj_h[0], obj_h[1], P).reshape(grid.shape)
    hand_in = inside_mask(hand_h[0], hand_h[1], P).reshape(grid.shape)
    return {"hand_h": hand_h, "obj_h": obj_h, "hand_w": hand_w, "obj_w": obj_w, "wTh": wTh,
            "cams": cams, "labels": labels, "depth": depth, "hand_depth": hand_depth, "grid": grid,
            "obj_in": obj_in, "hand_in": hand_in}


def views_of(scene, labels=None):
    labels = scene["labels"] if labels is None else labels
    return [dict(c, labels=lab) for c, lab in zip(scene["cams"], labels)]
