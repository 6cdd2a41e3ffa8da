"""SDF grid → triangle mesh (scikit-image marching cubes), back in metric grid-frame coordinates.

``grid_to_mesh(sdf, grid)`` returns a :class:`MeshResult`. When there is no surface (the grid is
all one sign, all NaN, or the level lies outside the values) it returns an *empty* result with
``ok == False`` and a ``reason`` string instead of raising deep inside scikit-image.

Vertex positions: sample ``[i, j, k]`` of the grid sits at ``grid.index_to_point((i, j, k))`` (cell
centres, see :mod:`hoi_core.geometry.grid`); marching cubes works in index units, and the vertices
are mapped with the same affine map, so a sphere SDF gives a sphere of the right radius and centre
in metres. Faces are oriented with outward normals for SDFs that are negative inside.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hoi_core.errors import InputError
from hoi_core.geometry.grid import GridSpec


@dataclass
class MeshResult:
    """A mesh in metres (grid frame), or an empty result with the reason why."""

    vertices: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=np.float32))
    faces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3), dtype=np.int32))
    normals: np.ndarray | None = None
    reason: str | None = None
    n_components: int = 0

    @property
    def ok(self) -> bool:
        return self.reason is None and len(self.faces) > 0

    @property
    def empty(self) -> bool:
        return len(self.faces) == 0

    def __bool__(self) -> bool:
        return self.ok

    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)


def _empty(reason: str) -> MeshResult:
    return MeshResult(reason=reason)


def grid_to_mesh(sdf, grid: GridSpec, level: float = 0.0, largest_component: bool = False,
                 step_size: int = 1) -> MeshResult:
    """Extract the ``level`` iso-surface of ``sdf`` (R,R,R) on ``grid`` as a metric mesh.

    ``largest_component`` keeps only the connected component with the most faces (the GF protocol
    step). NaN values are treated as "outside" (+inf) so a partly-NaN grid still meshes; an
    all-NaN grid gives an empty result.
    """
    a = np.asarray(sdf)
    if not isinstance(grid, GridSpec):
        raise InputError(f"grid must be a GridSpec, got {type(grid).__name__}")
    if a.shape != grid.shape:
        raise InputError(f"sdf grid has shape {a.shape}, expected {grid.shape} for res {grid.res}")
    a = a.astype(np.float32, copy=False)
    finite = np.isfinite(a)
    if not finite.any():
        return _empty("grid has no finite values")
    if not finite.all():
        big = np.float32(max(abs(float(np.nanmax(np.where(finite, a, np.nan)))), abs(level)) + 1.0)
        a = np.where(finite, a, big)
    lo, hi = float(a.min()), float(a.max())
    if not (lo < level < hi):
        side = "inside" if hi <= level else "outside"
        return _empty(f"no surface: every value is {side} level {level} (min {lo:.4g}, max {hi:.4g})")
    from skimage import measure

    try:
        verts, faces, normals, _ = measure.marching_cubes(a, level=level, step_size=step_size,
                                                          allow_degenerate=False)
    except (ValueError, RuntimeError) as e:   # skimage's own "surface not found" cases
        return _empty(f"marching cubes found no surface: {e}")
    if len(faces) == 0:
        return _empty("marching cubes produced no faces")
    verts = grid.index_to_point(verts)
    faces = faces.astype(np.int64)
    n_comp = 1
    if largest_component:
        faces, n_comp = _largest_component(faces, len(verts))
        used = np.unique(faces)
        remap = np.full(len(verts), -1, dtype=np.int64)
        remap[used] = np.arange(len(used))
        verts, normals, faces = verts[used], normals[used], remap[faces]
    else:
        n_comp = _count_components(faces, len(verts))
    return MeshResult(vertices=verts.astype(np.float32), faces=faces.astype(np.int32),
                      normals=-normals.astype(np.float32), reason=None, n_components=n_comp)


def _face_labels(faces: np.ndarray, n_verts: int) -> tuple[np.ndarray, int]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]]])
    g = coo_matrix((np.ones(len(e), dtype=np.int8), (e[:, 0], e[:, 1])), shape=(n_verts, n_verts))
    n, vlab = connected_components(g, directed=False)
    return vlab[faces[:, 0]], n


def _count_components(faces, n_verts) -> int:
    flab, _ = _face_labels(faces, n_verts)
    return int(len(np.unique(flab)))


def _largest_component(faces, n_verts):
    flab, _ = _face_labels(faces, n_verts)
    labs, counts = np.unique(flab, return_counts=True)
    keep = labs[np.argmax(counts)]
    return faces[flab == keep], int(len(labs))
