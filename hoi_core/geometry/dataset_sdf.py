"""Moved: the batch TSDF job of ``hoi dataset sdf`` is a dataset job and lives in
:mod:`hoi_core.data.sdf`; this module re-exports it for old imports."""
from __future__ import annotations

from hoi_core.data.sdf import (  # noqa: F401
    ANNOTATIONS,
    FRAMES,
    HAND_PLY,
    OBJECT_PLY,
    SDF_VERSION,
    TEMP_PREFIX,
    _load_ply,
    _read_wTh,
    frame_tsdf,
    list_frames,
    load_frame_sdf,
    process_dataset,
    sdf_filename,
    write_frame_sdf,
    write_sdf_npz,
)
