"""Generator of the built-in hand's rest surface (run once; the result ships as data/builtin_right.npz).

    python -m hoi_core.hand.builtin            # rewrites hoi_core/hand/data/builtin_right.npz

The surface is the zero level set of :func:`hoi_core.hand.skeleton.hand_sdf` (a smooth union of
round cones and a rounded-box palm) extracted by marching cubes on a 1.2 mm grid, then decimated
by libigl's edge collapse to ~3k vertices. It is closed, manifold and consistently oriented
(outward normals). Only generation needs scikit-image and libigl; loading is numpy only
(:mod:`hoi_core.hand.numpy_hand`). The process is deterministic.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from hoi_core import atomic
from hoi_core.hand import skeleton

DATA = Path(__file__).with_name("data") / "builtin_right.npz"
VOXEL = 0.0012
TARGET_FACES = 6000


def generate(voxel: float = VOXEL, target_faces: int = TARGET_FACES):
    """Return (vertices (V,3) float64, faces (F,3) int64) of the rest right hand."""
    import igl
    from skimage import measure

    lo = np.array([-0.040, -0.060, -0.060])
    hi = np.array([0.205, 0.105, 0.025])
    n = np.ceil((hi - lo) / voxel).astype(int) + 1
    axes = [lo[i] + voxel * np.arange(n[i]) for i in range(3)]
    sdf = np.empty(tuple(n), dtype=np.float32)
    for i in range(n[0]):  # slab by slab keeps memory small
        P = np.stack(np.meshgrid(axes[0][i:i + 1], axes[1], axes[2], indexing="ij"), -1)
        sdf[i] = skeleton.hand_sdf(P.reshape(-1, 3)).reshape(n[1], n[2])
    sdf = np.pad(sdf, 1, constant_values=1.0)  # guarantee a closed surface
    verts, faces, _n, _v = measure.marching_cubes(sdf, 0.0, spacing=(voxel,) * 3,
                                                  allow_degenerate=False)
    verts = verts - voxel + lo
    verts, faces = _merge(verts, faces)
    V, F, _J, _I = igl.decimate(np.asfortranarray(verts, dtype=np.float64),
                                np.asfortranarray(faces, dtype=np.int32), target_faces)
    V, F = _merge(np.asarray(V), np.asarray(F))
    # orient outward: the signed volume must be positive
    vol = np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6.0
    if vol < 0:
        F = F[:, ::-1]
    return V, F.astype(np.int64)


def _merge(v, f, tol=1e-9):
    key = np.round(v / tol).astype(np.int64) if tol else v
    _, first, inv = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inv = inv.reshape(-1)
    f = inv[f]
    f = f[(f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])]
    used = np.unique(f)
    remap = -np.ones(len(first), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return v[first][used], remap[f]


def write(path: Path = DATA) -> Path:
    V, F = generate()
    with atomic.open_write(path, "wb") as fh:
        np.savez_compressed(fh, vertices=V.astype(np.float32), faces=F.astype(np.int32))
    return path


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=DATA)
    args = ap.parse_args(argv)
    p = write(args.out)
    d = np.load(p)
    print(f"wrote {p}: {len(d['vertices'])} vertices, {len(d['faces'])} faces, "
          f"{p.stat().st_size / 1024:.0f} KB")


if __name__ == "__main__":
    main()
