"""Grasp synthesis and grasp quality (see :mod:`hoi_core.grasp.synthesize`, :mod:`hoi_core.grasp.quality`).

    from hoi_core.grasp import synthesize_grasps
    grasps = synthesize_grasps(object_mesh, n=5, rng=0)   # best first, hand params in frame o
"""
from __future__ import annotations

__all__ = ["Grasp", "synthesize_grasps", "GOALS"]


def __getattr__(name):
    if name in ("Grasp", "synthesize_grasps"):
        from hoi_core.grasp import synthesize
        return getattr(synthesize, name)
    if name == "GOALS":
        from hoi_core.grasp.quality import GOALS
        return GOALS
    raise AttributeError(f"module 'hoi_core.grasp' has no attribute {name!r}")
