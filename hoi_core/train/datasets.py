"""Moved: the dataset loaders live in :mod:`hoi_core.data.frames` (the one dataset access layer).

This module re-exports them for old imports; new code imports ``hoi_core.data.frames``.
"""
from __future__ import annotations

from hoi_core.data.frames import (  # noqa: F401
    PARTS,
    ViewData,
    _matrix,
    _read_png,
    frame_hand,
    frame_side,
    frame_wTh,
    frames_with_sdf,
    list_frames,
    load_sdf,
    load_view,
    read_json as _read_json,
    sdf_name,
    view_names,
)
