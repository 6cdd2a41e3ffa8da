"""Scene descriptions: the SceneSpec seam (``spec``, standard library only), the seeded samplers
(``sample``), job files (``job``) and planning (``plan``).

Importing this package imports nothing else, so ``from hoi_core.scene import spec`` works in a
Blender without numpy extras; ``sample``/``plan`` need numpy and the rest of hoi_core.
"""
