"""Torch helpers for fields on the cubic grids of :mod:`hoi_core.geometry.grid`, shared by the decoders
(P-VQ-VAE, iHOI) and the refinement/grasp losses that read a decoded grid.

Normalised frame ``n``: the grid cube is [-1, 1]³, voxel centres at (i + 0.5) / R · 2 − 1 (cell-centred,
index order x, y, z = C order, as :class:`~hoi_core.geometry.grid.GridSpec`).
"""
from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F


def voxel_centres_n(res: int, device=None) -> torch.Tensor:
    """(res³, 3) voxel centres of an res³ grid in the normalised frame n, index order x, y, z (C order)."""
    c = (torch.arange(res, dtype=torch.float32, device=device) + 0.5) / res * 2.0 - 1.0
    x, y, z = torch.meshgrid(c, c, c, indexing="ij")
    return torch.stack([x, y, z], dim=-1).reshape(-1, 3)


def sample_grid(vol: torch.Tensor, pts_n: torch.Tensor) -> torch.Tensor:
    """Trilinear samples of vol (B, C, X, Y, Z) at pts_n (B, M, 3) (x, y, z in [-1, 1]) → (B, M, C);
    border values outside; differentiable in the points."""
    B, M = pts_n.shape[:2]
    g = pts_n[..., [2, 1, 0]].reshape(B, M, 1, 1, 3)  # grid_sample wants (W, H, D) = (z, y, x)
    out = F.grid_sample(vol, g, mode="bilinear", padding_mode="border", align_corners=False)
    return out.reshape(B, vol.shape[1], M).transpose(1, 2)


def to_normalised(points: torch.Tensor, grid) -> torch.Tensor:
    """Points in the grid's frame (metres) → the normalised frame n of ``grid`` (a GridSpec)."""
    c = torch.as_tensor(np.asarray(grid.center, np.float64), dtype=points.dtype, device=points.device)
    return (points - c) / (grid.side / 2)


def sample_values(values: torch.Tensor, grid, points: torch.Tensor) -> torch.Tensor:
    """A (R, R, R) field on ``grid`` at points (N, 3) in its frame → (N,) (trilinear, border outside)."""
    v = values.to(points.dtype)[None, None]
    return sample_grid(v, to_normalised(points, grid)[None])[0, :, 0]


def decode_near(ev, res: int, band: float, device=None, stats: dict | None = None) -> torch.Tensor:
    """Coarse-to-fine decoding of a truncated field to an res³ grid (values in units of the truncation,
    in [-1, 1]). ``ev(points_n (M, 3)) → (M,)`` evaluates the field; ``band`` = grid side / truncation.

    A 16³ (or coarser) dense pass, then at each doubling only voxels whose upsampled value is within
    1.5 coarse voxel diagonals of the surface (capped at 0.9 truncations) are evaluated; the others keep
    the upsampled value (far from the surface its sign is all marching cubes needs). Identical to dense
    decoding in the band (tested). ``stats["points"]`` receives the number of evaluations.
    """
    levels = [int(res)]
    while levels[0] % 2 == 0 and levels[0] > 16:
        levels.insert(0, levels[0] // 2)
    vals = ev(voxel_centres_n(levels[0], device)).reshape((levels[0],) * 3).clamp(-1, 1)
    count = levels[0] ** 3
    for prev, r in zip(levels[:-1], levels[1:]):
        up = F.interpolate(vals[None, None], size=(r, r, r), mode="trilinear", align_corners=False)[0, 0]
        thr = min(0.9, 1.5 * math.sqrt(3) * band / prev)
        idx = (up.abs() < thr).flatten().nonzero().flatten()
        flat = up.flatten().clone()
        if idx.numel():
            i = idx // (r * r)
            j = (idx // r) % r
            k = idx % r
            pts = (torch.stack([i, j, k], 1).float() + 0.5) / r * 2.0 - 1.0
            flat[idx] = ev(pts).clamp(-1, 1)
        count += int(idx.numel())
        vals = flat.reshape(r, r, r)
    if stats is not None:
        stats["points"] = count
    return vals
