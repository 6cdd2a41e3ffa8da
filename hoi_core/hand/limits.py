"""Anatomical joint limits of the 15 finger joints (numpy and torch).

Each joint's axis-angle vector r (3,) is read in that joint's anatomical basis
(:func:`hoi_core.hand.skeleton.anatomical_axes`): a = A^T r = (flexion, abduction, twist) in
radians, where the twist axis is the rest bone direction, positive flexion turns the segment
toward the palm, and positive abduction turns a finger toward the thumb side (for the thumb:
radial abduction, away from the index). The limits are a box in a; ``clamp`` projects onto it,
``penalty`` is the squared excess (differentiable), ``sample_pose`` draws inside it.

All functions take ``side``: a left hand's pose is first mirrored to the equivalent right-hand
pose (axis-angle (x, y, z) -> (-x, y, -z) under the y -> -y mirror), so the limits mean the same
anatomy on both sides.
"""
from __future__ import annotations

import numpy as np

from hoi_core.hand import skeleton

# (flex_lo, flex_hi, abd_lo, abd_hi, twist_lo, twist_hi) in radians, joints 1..15 (MANO order)
_MCP_FLEX = (-0.35, 1.57)
_PIP = (-0.10, 1.92, -0.08, 0.08, -0.08, 0.08)
_DIP = (-0.20, 1.40, -0.08, 0.08, -0.08, 0.08)
LIMITS = np.array([
    (*_MCP_FLEX, -0.25, 0.40, -0.20, 0.20), _PIP, _DIP,   # index
    (*_MCP_FLEX, -0.30, 0.30, -0.20, 0.20), _PIP, _DIP,   # middle
    (*_MCP_FLEX, -0.50, 0.20, -0.20, 0.20), _PIP, _DIP,   # pinky
    (*_MCP_FLEX, -0.35, 0.25, -0.20, 0.20), _PIP, _DIP,   # ring
    (-0.50, 1.10, -0.60, 0.60, -0.40, 0.70),              # thumb CMC
    (-0.20, 1.00, -0.25, 0.25, -0.25, 0.25),              # thumb MCP
    (-0.35, 1.40, -0.10, 0.10, -0.10, 0.10),              # thumb IP
], dtype=np.float64)
LOWER = LIMITS[:, 0::2].copy()   # (15,3) lower bounds of (flex, abd, twist)
UPPER = LIMITS[:, 1::2].copy()   # (15,3)
AXES = skeleton.anatomical_axes()[1:]  # (15,3,3), columns = flexion, abduction, twist
MIRROR_SIGN = np.array([-1.0, 1.0, -1.0])


def _is_torch(x):
    return type(x).__module__.startswith("torch")


def _check_side(side):
    if side not in ("right", "left"):
        raise ValueError(f"side must be 'right' or 'left', not {side!r}")


def mirror_pose(pose):
    """Axis-angle pose (...,3k) of one side -> the mirror-image pose of the other side."""
    if _is_torch(pose):
        import torch
        s = torch.tensor(MIRROR_SIGN, dtype=pose.dtype, device=pose.device)
    else:
        pose = np.asarray(pose, dtype=np.float64)
        s = MIRROR_SIGN
    shp = pose.shape
    return (pose.reshape(shp[:-1] + (shp[-1] // 3, 3)) * s).reshape(shp)


def to_anatomical(hand_pose, side="right"):
    """(...,45) axis-angle -> (...,15,3) (flexion, abduction, twist)."""
    _check_side(side)
    if side == "left":
        hand_pose = mirror_pose(hand_pose)
    if _is_torch(hand_pose):
        import torch
        A = torch.tensor(AXES, dtype=hand_pose.dtype, device=hand_pose.device)
        r = hand_pose.reshape(hand_pose.shape[:-1] + (15, 3))
        return torch.einsum("jik,...ji->...jk", A, r)
    r = np.asarray(hand_pose, dtype=np.float64).reshape(np.shape(hand_pose)[:-1] + (15, 3))
    return np.einsum("jik,...ji->...jk", AXES, r)


def from_anatomical(angles, side="right"):
    """(...,15,3) (flexion, abduction, twist) -> (...,45) axis-angle."""
    _check_side(side)
    if _is_torch(angles):
        import torch
        A = torch.tensor(AXES, dtype=angles.dtype, device=angles.device)
        r = torch.einsum("jik,...jk->...ji", A, angles)
    else:
        r = np.einsum("jik,...jk->...ji", AXES, np.asarray(angles, dtype=np.float64))
    pose = r.reshape(r.shape[:-2] + (45,))
    return mirror_pose(pose) if side == "left" else pose


def _bounds_like(x):
    if _is_torch(x):
        import torch
        return (torch.tensor(LOWER, dtype=x.dtype, device=x.device),
                torch.tensor(UPPER, dtype=x.dtype, device=x.device))
    return LOWER, UPPER


def clamp(hand_pose, side="right"):
    """Project a pose (...,45) onto the joint limits (numpy in, numpy out; torch in, torch out)."""
    a = to_anatomical(hand_pose, side)
    lo, hi = _bounds_like(a)
    if _is_torch(a):
        import torch
        a = torch.minimum(torch.maximum(a, lo), hi)
    else:
        a = np.clip(a, lo, hi)
    return from_anatomical(a, side)


def penalty(hand_pose, side="right"):
    """(...,) sum of squared excess beyond the limits (rad^2); zero inside. Differentiable."""
    a = to_anatomical(hand_pose, side)
    lo, hi = _bounds_like(a)
    if _is_torch(a):
        import torch
        ex = torch.relu(lo - a) + torch.relu(a - hi)
    else:
        ex = np.maximum(lo - a, 0.0) + np.maximum(a - hi, 0.0)
    return (ex * ex).sum(axis=(-1, -2)) if not _is_torch(a) else (ex * ex).sum(dim=(-1, -2))


def within(hand_pose, side="right", tol=1e-6):
    """(...,) bool: is each pose inside the limits (up to tol)?"""
    a = np.asarray(to_anatomical(np.asarray(hand_pose, dtype=np.float64), side))
    return np.all((a >= LOWER - tol) & (a <= UPPER + tol), axis=(-1, -2))


def sample_pose(rng, n, side="right", scale=1.0):
    """(n,45) poses drawn uniformly inside the limits.

    ``rng`` is a ``numpy.random.Generator`` or an int seed; ``scale`` (0..1] shrinks the box
    toward the flat hand (scale=0.5 gives milder poses).
    """
    rng = np.random.default_rng(rng)
    if not (0.0 < scale <= 1.0):
        raise ValueError(f"scale must be in (0, 1], got {scale}")
    lo = np.minimum(LOWER * scale, 0.0)
    hi = np.maximum(UPPER * scale, 0.0)
    a = rng.uniform(lo, hi, size=(int(n), 15, 3))
    return from_anatomical(a, side)
