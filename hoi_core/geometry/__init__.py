"""Geometry core: hand-frame grids, truncated SDFs, marching cubes, transforms and cameras.

Modules (import the one you need; nothing heavy is imported here):

- :mod:`hoi_core.geometry.grid`       — :class:`GridSpec`, the hand-frame grid ``HAND_GRID``
- :mod:`hoi_core.geometry.sdf`        — :func:`mesh_to_tsdf` (fast truncated SDF in a grid)
- :mod:`hoi_core.geometry.marching`   — :func:`grid_to_mesh` (marching cubes back to metres)
- :mod:`hoi_core.geometry.sampling`   — seeded area-weighted surface sampling
- :mod:`hoi_core.geometry.transforms` — 4×4 ``aTb`` helpers
- :mod:`hoi_core.geometry.camera`     — OpenCV projection helpers (pure numpy)
- :mod:`hoi_core.geometry.mesh`       — vertex normals
"""
