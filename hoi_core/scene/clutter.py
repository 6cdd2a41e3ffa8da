"""Clutter: distractor objects standing on the table around the hand-object pair
(:func:`place_distractors`), placed by their bounding discs on the table (:func:`xy_disc`)."""
from __future__ import annotations

import math

import numpy as np

from hoi_core.scene.rig import _rigid, _rot_z

#: Most distractors per frame (job ``[scene].clutter``, ``hoi scene sample --clutter``): a table
#: holds far fewer around the hand (the rest are counted as unplaced), and each one costs planning
#: time; instance ids (uint8) would allow 251.
MAX_CLUTTER = 32


def xy_disc(points) -> tuple[np.ndarray, float]:
    """Bounding disc (centre of the x-y bounding box, radius) of points projected on the table."""
    p = np.asarray(points, np.float64)[:, :2]
    c = (p.min(0) + p.max(0)) / 2
    return c, float(np.linalg.norm(p - c, axis=1).max())


def place_distractors(rng: np.random.Generator, n: int, categories, keepout: list[tuple[np.ndarray, float]],
                      table_size=(1.2, 1.2), table_z: float = 0.0, margin: float = 0.02,
                      ring: float = 0.35, tries: int = 40) -> tuple[list[tuple], int]:
    """Sample ``n`` distractor objects standing on the table (their frame rests on z = 0) with a
    random yaw, at positions whose bounding discs overlap neither the ``keepout`` discs (the
    hand-object pair) nor each other and stay on the table. Returns ([(ObjectMesh, wTo)], number
    that could not be placed)."""
    from hoi_core.objects import sample_object

    placed, discs, missed = [], list(keepout), 0
    half = np.asarray(table_size, np.float64) / 2
    centre = keepout[0][0] if keepout else np.zeros(2)
    for _ in range(int(n)):
        cat = str(rng.choice(list(categories)))
        obj = sample_object(cat, rng)
        yaw = rng.uniform(0, 2 * math.pi)
        R = _rot_z(yaw)
        c_o, r_o = xy_disc(obj.vertices @ R.T)
        ok = False
        for _t in range(tries):
            rmin = max(r for _, r in keepout[:1]) + r_o + margin if keepout else r_o
            dist = rng.uniform(rmin, rmin + ring)
            ang = rng.uniform(0, 2 * math.pi)
            p = centre + dist * np.array([math.cos(ang), math.sin(ang)])
            if np.any(np.abs(p) + r_o > half):
                continue
            if all(np.linalg.norm(p - c) >= r + r_o + margin for c, r in discs):
                ok = True
                break
        if not ok:
            missed += 1
            continue
        t = np.array([p[0] - c_o[0], p[1] - c_o[1], table_z])
        placed.append((obj, _rigid(R, t)))
        discs.append((p, r_o))
    return placed, missed
