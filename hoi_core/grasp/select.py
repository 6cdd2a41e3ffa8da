"""Ranking and selection of evaluated grasp candidates: the back-off of a grasp that misses the
penetration goal by a little (:func:`back_off`), the ranking key (:func:`rank_key`) and the
diverse selection (:func:`select_diverse`)."""
from __future__ import annotations

import numpy as np
import torch

from hoi_core.grasp import quality as Q


def back_off(hv, hand_f, labels, ov, of, sdf, q, tries: int = 3):
    """A grasp that misses only the penetration goal by a little (up to twice it) is moved out of
    the object along the outward normal at its deepest vertex by the excess (+0.1 mm), up to
    ``tries`` times; the move is kept only when the grasp then passes the static goals. Returns
    the translation (object frame) and the grasp's static quality."""
    goal = Q.GOALS["max_penetration_mm"]
    shift, q0 = np.zeros(3), q
    if Q.passes(q, with_sim=False) or not goal < q["max_penetration_mm"] <= 2 * goal:
        return shift, q
    s = Q.exact_sdf(hv, ov, of)
    for _ in range(tries):
        k = int(np.argmin(s))
        n = sdf.normals(torch.tensor(hv[k] + shift, dtype=torch.float32)).numpy().astype(np.float64)
        step = (max(-s[k], 0.0) - goal * 1e-3 + 1e-4) * n
        trial = shift + step
        q2 = Q.static_quality(hv + trial, hand_f, labels, ov, of, volume=False)
        if Q.passes(q2, with_sim=False):
            return trial, q2
        if q2["max_penetration_mm"] >= q["max_penetration_mm"]:
            break
        shift, q = trial, q2
        s = Q.exact_sdf(hv + shift, ov, of)
    return np.zeros(3), q0


def rank_key(q: dict) -> tuple:
    """Sort key of a candidate's quality, best largest: all goals passed (simulated), the static
    goals, then less simulation displacement, penetration beyond 1 mm, more contact regions, less
    distance."""
    return (
        Q.passes(q, with_sim=True) and "sim_displacement_cm" in q,
        Q.passes(q, with_sim=False),
        -min(q.get("sim_displacement_cm", 1e3), 1e3) if Q.passes(q, with_sim=False) else 0.0,
        -max(q["max_penetration_mm"] - 1.0, 0.0),
        q["n_contact_regions"],
        -q["min_distance_mm"],
    )


def select_diverse(order, wrists, rotations, n: int, min_distance: float = 0.015,
                   min_angle_deg: float = 25.0) -> list[int]:
    """Up to ``n`` candidate indices taken from ``order`` (best first): first only candidates whose
    wrist is at least ``min_distance`` (m) or ``min_angle_deg`` away from every one already
    chosen, then (when fewer than ``n``) the rest in order. ``wrists`` (B,3), ``rotations`` (B,3,3)
    are the candidates' wrist joints and global rotations."""
    chosen: list[int] = []
    for strict in (True, False):
        for b in order:
            if len(chosen) >= n or b in chosen:
                continue
            if strict and any(np.linalg.norm(wrists[b] - wrists[c]) < min_distance and
                              np.degrees(np.arccos(np.clip((np.trace(rotations[b].T @ rotations[c]) - 1) / 2, -1, 1)))
                              < min_angle_deg
                              for c in chosen):
                continue
            chosen.append(b)
    return chosen
