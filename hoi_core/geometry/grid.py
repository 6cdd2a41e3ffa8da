"""The hand-frame voxel grid, defined once for the whole project.

A :class:`GridSpec` is an axis-aligned cube of ``res`` samples per axis. Samples sit at the
*centres* of ``res`` equal cells that tile the cube ``[center - side/2, center + side/2]``:

    x_i = center_x - side/2 + (i + 0.5) * voxel,   voxel = side / res,   i = 0 .. res-1

(the same for y with j and z with k). Arrays over the grid are indexed ``[i, j, k]`` = (x, y, z).
The project's default grid :data:`HAND_GRID` lives in the hand frame ``h`` (metres): centre
(0.06, 0.0, -0.03), side 0.32, which holds a hand (wrist at the origin, fingers along +x, palm
facing -z) and the object it holds. Resolutions used are 32, 64 and 128; the default truncation of
SDFs stored on these grids is :data:`DEFAULT_TRUNC` = 0.02 m.

Pure numpy (no trimesh, no torch), so every part of the project can import it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Default truncation distance (metres) of TSDFs on the hand-frame grid.
DEFAULT_TRUNC = 0.02
#: Centre (metres, hand frame) and side (metres) of the hand-frame grid.
HAND_GRID_CENTER = (0.06, 0.0, -0.03)
HAND_GRID_SIDE = 0.32
#: Resolutions the project uses.
RESOLUTIONS = (32, 64, 128)


@dataclass(frozen=True)
class GridSpec:
    """An axis-aligned cubic grid of ``res``³ cell-centred samples.

    ``center`` (3,) and ``side`` are in metres, in whatever frame the grid lives in (the hand
    frame for :data:`HAND_GRID`).
    """

    res: int = 64
    center: tuple = HAND_GRID_CENTER
    side: float = HAND_GRID_SIDE
    frame: str = field(default="h", compare=True)

    def __post_init__(self):
        if int(self.res) != self.res or self.res < 2:
            raise ValueError(f"GridSpec.res must be an integer >= 2, got {self.res!r}")
        c = tuple(float(v) for v in np.asarray(self.center, dtype=float).reshape(-1))
        if len(c) != 3 or not all(np.isfinite(c)):
            raise ValueError(f"GridSpec.center must be 3 finite numbers, got {self.center!r}")
        if not (np.isfinite(self.side) and self.side > 0):
            raise ValueError(f"GridSpec.side must be a positive number, got {self.side!r}")
        object.__setattr__(self, "res", int(self.res))
        object.__setattr__(self, "center", c)
        object.__setattr__(self, "side", float(self.side))

    # -- derived quantities -------------------------------------------------------------
    @property
    def voxel(self) -> float:
        """Cell size (metres): ``side / res``."""
        return self.side / self.res

    @property
    def lower(self) -> np.ndarray:
        """Lower corner of the cube (not a sample position), (3,)."""
        return np.asarray(self.center) - self.side / 2.0

    @property
    def upper(self) -> np.ndarray:
        """Upper corner of the cube, (3,)."""
        return np.asarray(self.center) + self.side / 2.0

    @property
    def origin(self) -> np.ndarray:
        """Position of sample [0, 0, 0] (the first cell centre), (3,)."""
        return self.lower + 0.5 * self.voxel

    @property
    def shape(self) -> tuple:
        return (self.res, self.res, self.res)

    def axis(self) -> np.ndarray:
        """Sample coordinates along one axis relative to nothing: (res,) offsets from ``lower``."""
        return (np.arange(self.res) + 0.5) * self.voxel

    def axes(self) -> tuple:
        """The three 1-D coordinate arrays (x, y, z), each (res,)."""
        a = self.axis()
        lo = self.lower
        return (lo[0] + a, lo[1] + a, lo[2] + a)

    def points(self, flat: bool = False, dtype=np.float64) -> np.ndarray:
        """Sample positions: (res, res, res, 3) indexed [i, j, k], or (res³, 3) in C order if ``flat``.

        ``points(flat=True)[n]`` is the position of ``grid_array.reshape(-1)[n]``.
        """
        x, y, z = self.axes()
        p = np.stack(np.meshgrid(x, y, z, indexing="ij"), axis=-1).astype(dtype, copy=False)
        return p.reshape(-1, 3) if flat else p

    # -- index <-> metric --------------------------------------------------------------
    def index_to_point(self, ijk) -> np.ndarray:
        """Continuous grid index (…,3) → metric position (…,3). Integer indices are sample centres."""
        return self.origin + np.asarray(ijk, dtype=float) * self.voxel

    def point_to_index(self, p) -> np.ndarray:
        """Metric position (…,3) → continuous grid index (…,3) (inverse of :meth:`index_to_point`)."""
        return (np.asarray(p, dtype=float) - self.origin) / self.voxel

    def hTn(self) -> np.ndarray:
        """4×4 mapping normalised grid coordinates ``n`` ∈ [-1, 1]³ (cube corners) to the grid frame."""
        m = np.eye(4)
        m[:3, :3] *= self.side / 2.0
        m[:3, 3] = self.center
        return m

    def nTh(self) -> np.ndarray:
        """4×4 mapping the grid frame to normalised coordinates ``n`` ∈ [-1, 1]³ (inverse of hTn)."""
        m = np.eye(4)
        m[:3, :3] /= self.side / 2.0
        m[:3, 3] = -np.asarray(self.center) / (self.side / 2.0)
        return m

    def contains(self, p) -> np.ndarray:
        """Boolean (…,) mask: inside the cube ``[lower, upper]``."""
        p = np.asarray(p, dtype=float)
        return np.all((p >= self.lower) & (p <= self.upper), axis=-1)

    # -- metadata ----------------------------------------------------------------------
    def to_dict(self) -> dict:
        return {"res": self.res, "center": list(self.center), "side": self.side, "frame": self.frame,
                "voxel": self.voxel, "sample_at": "cell centres"}

    @classmethod
    def from_dict(cls, d: dict) -> "GridSpec":
        return cls(res=int(d["res"]), center=tuple(d["center"]), side=float(d["side"]),
                   frame=str(d.get("frame", "h")))

    def with_res(self, res: int) -> "GridSpec":
        return GridSpec(res=res, center=self.center, side=self.side, frame=self.frame)


#: The project's hand-frame grid at 64³ (use ``HAND_GRID.with_res(128)`` for others).
HAND_GRID = GridSpec(64, HAND_GRID_CENTER, HAND_GRID_SIDE, "h")


def hand_grid(res: int = 64) -> GridSpec:
    """The hand-frame grid at resolution ``res``."""
    return HAND_GRID.with_res(res)
