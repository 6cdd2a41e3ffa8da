"""A dense signed-distance grid of an object, sampled differentiably in torch.

Grasp optimisation queries the object SDF at thousands of hand points for hundreds of steps, so
the SDF is computed once on a grid and read with trilinear interpolation
(``torch.nn.functional.grid_sample``), which is fast, batched and differentiable in the query
points. Outside the grid the value is the value at the nearest grid point plus the distance to
the grid box, so far-away hand points are still pulled toward the object.

How the grid is filled (exact where it matters, cheap elsewhere): exact signed distances
(point-cloud-utils: closest triangle distance, sign by fast winding number) are computed on a
coarse grid (3x the fine pitch); fine nodes whose interpolated coarse value lies within a band
around the surface are then computed exactly, the others keep the interpolated coarse value.
Negative inside, metres, in the object frame ``o``.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F


def exact_sdf(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Exact signed distance (metres, negative inside) of ``points`` (N,3) to a closed mesh."""
    import point_cloud_utils as pcu

    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0)
    one = len(p) == 1
    if one:  # point-cloud-utils answers a single query point wrongly (a 0-d, unsigned-looking value)
        p = np.concatenate([p, p])
    s, _fi, _bc = pcu.signed_distance_to_mesh(p, np.ascontiguousarray(vertices, np.float64),
                                              np.ascontiguousarray(faces, np.int32))
    s = np.asarray(s, np.float64).reshape(-1)
    return s[:1] if one else s


def _trilinear(values: np.ndarray, lo: np.ndarray, pitch: float, pts: np.ndarray) -> np.ndarray:
    """Trilinear interpolation of a node grid (nx, ny, nz) at points (N,3) (clamped to the grid)."""
    n = np.array(values.shape)
    hi = lo + pitch * (n - 1)
    g = torch.from_numpy(2.0 * (pts - lo) / (hi - lo) - 1.0).float().view(1, 1, 1, -1, 3)
    grid = torch.from_numpy(np.ascontiguousarray(values.transpose(2, 1, 0))).float()[None, None]
    out = F.grid_sample(grid, g, mode="bilinear", padding_mode="border", align_corners=True)
    return out.view(-1).double().numpy()


class ObjectSDF:
    """SDF grid of a closed mesh (object frame ``o``, metres).

    pitch: fine node spacing (metres); the default scales with the object (its smallest extent / 6,
    clipped to [1.5, 3] mm) and grows if the grid would exceed ``max_nodes``.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray, pitch: float | None = None,
                 margin: float = 0.03, band: float = 0.006, max_nodes: int = 1_500_000):
        v = np.asarray(vertices, np.float64)
        f = np.asarray(faces, np.int64)
        self.vertices, self.faces = v, f
        lo, hi = v.min(0) - margin, v.max(0) + margin
        ext = hi - lo
        if pitch is None:
            pitch = float(np.clip((v.max(0) - v.min(0)).min() / 6.0, 0.0015, 0.003))
        pitch = max(pitch, float((np.prod(ext) / max_nodes) ** (1 / 3)))
        dims = np.ceil(ext / pitch).astype(int) + 1
        self.lo, self.pitch, self.dims = lo, pitch, dims
        # coarse exact grid
        cp = 3 * pitch
        cdims = np.ceil(ext / cp).astype(int) + 1
        cax = [lo[i] + cp * np.arange(cdims[i]) for i in range(3)]
        cpts = np.stack(np.meshgrid(*cax, indexing="ij"), -1).reshape(-1, 3)
        coarse = exact_sdf(cpts, v, f).reshape(tuple(cdims))
        # fine grid: interpolate, then exact inside the band
        ax = [lo[i] + pitch * np.arange(dims[i]) for i in range(3)]
        pts = np.stack(np.meshgrid(*ax, indexing="ij"), -1).reshape(-1, 3)
        vals = _trilinear(coarse, lo, cp, pts)
        near = np.abs(vals) < band + 0.9 * cp  # |interpolation error| < half the coarse diagonal
        vals[near] = exact_sdf(pts[near], v, f)
        self.n_exact = int(near.sum())
        grid = vals.reshape(tuple(dims)).astype(np.float32)
        # grid_sample wants (N, C, D, H, W) with x -> W, y -> H, z -> D
        self.grid = torch.from_numpy(np.ascontiguousarray(grid.transpose(2, 1, 0)))[None, None]
        self._lo = torch.tensor(lo, dtype=torch.float32)
        self._hi = torch.tensor(lo + pitch * (dims - 1), dtype=torch.float32)

    @property
    def shape(self) -> tuple:
        return tuple(int(d) for d in self.dims)

    def __call__(self, points: torch.Tensor) -> torch.Tensor:
        """SDF at ``points`` (..., 3) torch (object frame) -> (...,), differentiable."""
        shp = points.shape[:-1]
        p = points.reshape(-1, 3).to(torch.float32)
        pc = torch.minimum(torch.maximum(p, self._lo), self._hi)
        outside = (p - pc).norm(dim=-1)
        g = 2.0 * (pc - self._lo) / (self._hi - self._lo) - 1.0
        s = F.grid_sample(self.grid, g.view(1, 1, 1, -1, 3), mode="bilinear", padding_mode="border",
                          align_corners=True).view(-1)
        return (s + outside).view(shp)

    def normals(self, points: torch.Tensor, eps: float | None = None) -> torch.Tensor:
        """Unit SDF gradient (outward normal) at ``points`` (..., 3) by central differences."""
        eps = 0.5 * self.pitch if eps is None else eps
        offs = torch.eye(3, dtype=points.dtype) * eps
        p = points[..., None, :]
        g = (self(p + offs) - self(p - offs)) / (2 * eps)
        return g / (g.norm(dim=-1, keepdim=True) + 1e-9)

    def exact(self, points: np.ndarray) -> np.ndarray:
        return exact_sdf(points, self.vertices, self.faces)
