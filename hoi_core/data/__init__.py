"""The rendered dataset: its layout (``format``, standard library only, also imported by the
Blender-side renderer), reading for training (``reader``) and validation (``check``).

This ``__init__`` imports nothing, so ``hoi_core.data.format`` stays importable inside Blender.
"""
