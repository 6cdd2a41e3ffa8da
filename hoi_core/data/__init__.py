"""The rendered dataset: its layout (``format``, standard library only, also imported by the
Blender-side renderer), the access layer every reader goes through (``frames``: frame list, wTh,
side, views, TSDFs, meshes; ``reader``: its object API; ``ply``: the one PLY reader), a frame's ground
truth as a Result (``ground_truth``), the TSDF job (``sdf``) and validation (``check``).

This ``__init__`` imports nothing, so ``hoi_core.data.format`` stays importable inside Blender.
"""
