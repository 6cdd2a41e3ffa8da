"""Articulated hand models with a MANO-compatible interface.

``from hoi_core.hand import HandModel`` (torch) — imported lazily so that the numpy-only parts
(:mod:`~hoi_core.hand.numpy_hand`, :mod:`~hoi_core.hand.poses`, :mod:`~hoi_core.hand.limits`,
:mod:`~hoi_core.hand.skeleton`) work without torch, e.g. inside Blender.
"""
from hoi_core.hand.skeleton import JOINT_NAMES, KEYPOINT_NAMES  # noqa: F401

__all__ = ["HandModel", "HandOutput", "JOINT_NAMES", "KEYPOINT_NAMES"]


def __getattr__(name):
    if name in ("HandModel", "HandOutput"):
        from hoi_core.hand import model
        return getattr(model, name)
    raise AttributeError(f"module 'hoi_core.hand' has no attribute {name!r}")
