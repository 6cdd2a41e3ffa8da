"""Synthetic scenes for the texture tests: meshes with a known colour function, seen by pinhole
cameras, rendered exactly (z-buffer + the colour function at each pixel centre's surface point)."""
from __future__ import annotations

import numpy as np

from hoi_core.data.raster import zbuffer
from hoi_core.geometry.transforms import look_at_cTw
from hoi_core.result import Mesh


def box(half=(0.05, 0.05, 0.05), n=6, centre=(0, 0, 0)) -> Mesh:
    """A closed box of 6 faces, each an n x n grid (outward, counter-clockwise triangles)."""
    vs, fs = [], []
    half = np.asarray(half, float)
    for axis in range(3):
        for sgn in (-1, 1):
            a, b = [i for i in range(3) if i != axis]
            s, t = np.meshgrid(np.linspace(-1, 1, n + 1), np.linspace(-1, 1, n + 1), indexing="ij")
            p = np.zeros(((n + 1) ** 2, 3))
            p[:, axis] = sgn
            p[:, a], p[:, b] = s.ravel(), t.ravel()
            idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1) + sum(len(v) for v in vs)
            q = np.stack([idx[:-1, :-1], idx[1:, :-1], idx[1:, 1:], idx[:-1, 1:]], -1).reshape(-1, 4)
            tri = np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])
            # orient outwards: normal of (a, b) ordering is +axis when the permutation is even
            nrm = np.cross(p[tri[0, 1] - idx.min()] - p[tri[0, 0] - idx.min()], p[tri[0, 2] - idx.min()] - p[tri[0, 0] - idx.min()])
            if nrm[axis] * sgn < 0:
                tri = tri[:, [0, 2, 1]]
            vs.append(p * half + centre)
            fs.append(tri)
    v = np.concatenate(vs)
    f = np.concatenate(fs)
    # weld duplicated edge vertices
    key = np.round(v * 1e6).astype(np.int64)
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    return Mesh(v[first], inv.reshape(-1)[f])


def smooth(p) -> np.ndarray:
    """A known, smoothly varying sRGB colour per world point (one sine per channel and axis)."""
    p = np.asarray(p, float)
    return 0.5 + 0.35 * np.sin(2 * np.pi * p / 0.08 + np.array([0.0, 1.0, 2.0]))


def pattern(p) -> np.ndarray:
    """A known sRGB colour per world point: a coarse 3D checker in two saturated colours on a ramp."""
    p = np.asarray(p, float)
    cell = np.floor((p + 0.0125) / 0.025).astype(np.int64).sum(1) % 2
    a = np.array([0.85, 0.25, 0.15])
    b = np.array([0.15, 0.45, 0.85])
    return np.where(cell[:, None] == 1, a, b)


def look_at(eye, target=(0, 0, 0), up=(0, 0, 1)) -> np.ndarray:
    """OpenCV cTw of a camera at ``eye`` looking at ``target`` (x right, y down, z forward)."""
    return look_at_cTw(eye, target, up)


def intrinsics(W=128, H=128, f=160.0) -> np.ndarray:
    return np.array([[f, 0, W / 2], [0, f, H / 2], [0, 0, 1.0]])


def render(meshes: list[tuple[Mesh, object]], K, cTw, W, H, background=(0.0, 0.0, 0.0)):
    """Exact sRGB float image of ``(mesh, colour function)`` pairs, and the (H, W) owner index (-1 bg)."""
    allv, allf, owner, off = [], [], [], 0
    for k, (m, _) in enumerate(meshes):
        allv.append(m.vertices.astype(float))
        allf.append(m.faces.astype(np.int64) + off)
        owner.append(np.full(len(m.faces), k))
        off += len(m.vertices)
    V, F, O = np.concatenate(allv), np.concatenate(allf), np.concatenate(owner)
    depth, tri = zbuffer(V, F, K, cTw, W, H)
    img = np.tile(np.asarray(background, float), (H, W, 1))
    own = np.full((H, W), -1)
    ys, xs = np.nonzero(tri >= 0)
    # back-project each pixel centre at its depth
    z = depth[ys, xs]
    pc = np.stack([(xs + 0.5 - K[0, 2]) / K[0, 0] * z, (ys + 0.5 - K[1, 2]) / K[1, 1] * z, z], 1)
    R, t = cTw[:3, :3], cTw[:3, 3]
    pw = (pc - t) @ R
    o = O[tri[ys, xs]]
    for k, (_, fn) in enumerate(meshes):
        sel = o == k
        img[ys[sel], xs[sel]] = fn(pw[sel])
    own[ys, xs] = o
    return img, own
