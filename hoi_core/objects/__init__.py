"""Objects: procedural everyday shapes (ObMan categories plus unseen ones) and user meshes.

>>> import numpy as np
>>> from hoi_core.objects import sample_object
>>> obj = sample_object("bottle", np.random.default_rng(0))
>>> obj.category, obj.to_trimesh().is_watertight
('bottle', True)

Object frame ``o``: metres, +z up, the object rests in a stable pose on the plane z = 0, with its
bounding box centred on x = y = 0 (see :mod:`hoi_core.objects.procedural`). User meshes loaded by
:func:`hoi_core.objects.io.load_mesh` keep their own frame unless a normalisation is asked for.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: The 8 ObMan categories (ids as used everywhere: lower case, underscores).
OBMAN_CATEGORIES: tuple[str, ...] = (
    "bottle", "bowl", "can", "jar", "knife", "cellphone", "camera", "remote_control",
)
#: Categories kept out of training for unseen-object evaluation.
UNSEEN_CATEGORIES: tuple[str, ...] = ("mug", "box", "ball", "banana", "drill", "spray_bottle")
#: All procedural categories.
CATEGORIES: tuple[str, ...] = OBMAN_CATEGORIES + UNSEEN_CATEGORIES

#: Face budget of a procedural object (meshes above it are simplified).
MAX_FACES = 8000


@dataclass
class ObjectMesh:
    """A watertight triangle mesh in the object frame ``o`` (metres) with its identity."""

    vertices: np.ndarray  # (N, 3) float64
    faces: np.ndarray  # (F, 3) int64
    category: str
    id: str
    params: dict[str, Any] = field(default_factory=dict)  # sampled dimensions (metres) etc.
    source: str = "procedural"  # "procedural" or the file it was loaded from
    split: str = "obman"  # "obman", "unseen" or "user"

    def __post_init__(self):
        self.vertices = np.ascontiguousarray(self.vertices, dtype=np.float64).reshape(-1, 3)
        self.faces = np.ascontiguousarray(self.faces, dtype=np.int64).reshape(-1, 3)

    # -- views ----------------------------------------------------------------------------------
    def to_trimesh(self):
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, process=False)

    @property
    def extents(self) -> np.ndarray:
        return self.vertices.max(0) - self.vertices.min(0)

    @property
    def volume(self) -> float:
        v = self.vertices[self.faces]
        return float(np.einsum("ij,ij->i", v[:, 0], np.cross(v[:, 1], v[:, 2])).sum() / 6.0)

    def manifest(self) -> dict[str, Any]:
        """JSON-serialisable description (identity, dimensions, counts)."""
        return {
            "category": self.category,
            "id": self.id,
            "split": self.split,
            "source": self.source,
            "n_vertices": int(len(self.vertices)),
            "n_faces": int(len(self.faces)),
            "extents_m": [float(x) for x in self.extents],
            "volume_cm3": self.volume * 1e6,
            "params": _jsonable(self.params),
        }


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x)
    if isinstance(x, (np.integer, int)) and not isinstance(x, bool):
        return int(x)
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    return x


def _as_rng(rng) -> np.random.Generator:
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (int, np.integer)):
        return np.random.default_rng(rng)
    raise TypeError(f"rng must be a numpy.random.Generator or an int seed, not {type(rng).__name__}")


#: Meshes below this many faces are refined (edges split) so that every category has a similar
#: tessellation density (useful for rendering, contact sampling and per-vertex metrics).
MIN_FACES = 1000


def manifold_to_arrays(man, max_faces: int = MAX_FACES) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and faces of a manifold3d.Manifold: refined above :data:`MIN_FACES` and
    simplified below ``max_faces`` if needed."""
    if man.num_tri() < MIN_FACES:
        man = man.refine(int(np.ceil(np.sqrt(MIN_FACES / max(man.num_tri(), 1)))))
    tol = 2e-4
    while man.num_tri() > max_faces and tol < 5e-3:
        man = man.simplify(tol)
        tol *= 1.6
    mesh = man.to_mesh()
    return np.asarray(mesh.vert_properties[:, :3], np.float64), np.asarray(mesh.tri_verts, np.int64)


def rest_on_ground(vertices: np.ndarray) -> np.ndarray:
    """Translate so that min z = 0 and the x-y bounding box is centred on the origin."""
    lo, hi = vertices.min(0), vertices.max(0)
    shift = np.array([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    return vertices + shift


def sample_object(category: str, rng=None, max_faces: int = MAX_FACES) -> ObjectMesh:
    """Sample one procedural object of ``category`` (see :data:`CATEGORIES`).

    ``rng`` is a ``numpy.random.Generator`` or an int seed; the same seed gives the same mesh.
    The id is ``<category>_<8 hex digits>`` drawn from ``rng``.
    """
    from hoi_core.errors import InputError
    from hoi_core.objects import procedural

    if category not in procedural.GENERATORS:
        raise InputError(f"unknown object category {category!r}; choose from {', '.join(CATEGORIES)}")
    rng = _as_rng(rng)
    oid = f"{category}_{int(rng.integers(0, 2**32)):08x}"
    man, params = procedural.GENERATORS[category](rng)
    if man.status() != __import__("manifold3d").Error.NoError or man.is_empty():
        raise RuntimeError(f"generator for {category} produced an invalid solid ({man.status()})")
    v, f = manifold_to_arrays(man, max_faces)
    v = rest_on_ground(v)
    obj = ObjectMesh(v, f, category, oid, params=params, source="procedural",
                     split="obman" if category in OBMAN_CATEGORIES else "unseen")
    if obj.volume <= 0:
        raise RuntimeError(f"generator for {category} produced a mesh with non-positive volume")
    return obj


def sample_objects(categories=None, n_per_category: int = 1, seed: int = 0) -> list[ObjectMesh]:
    """``n_per_category`` objects of each category; object i of a category uses seed ``(seed, cat, i)``."""
    cats = CATEGORIES if categories is None else tuple(categories)
    out = []
    for ci, cat in enumerate(cats):
        for i in range(n_per_category):
            out.append(sample_object(cat, np.random.default_rng([seed, CATEGORIES.index(cat), i])))
    return out


__all__ = [
    "CATEGORIES", "OBMAN_CATEGORIES", "UNSEEN_CATEGORIES", "ObjectMesh", "sample_object",
    "sample_objects", "MAX_FACES",
]
