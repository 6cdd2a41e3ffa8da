"""Textures for reconstructed meshes (docs/texture.md).

- :mod:`hoi_core.texture.atlas` — :func:`unwrap`: a UV atlas with xatlas (charts packed with padding)
- :mod:`hoi_core.texture.bake`  — :func:`bake` colours per texel from calibrated views (visibility
  against every mesh of the scene, view-angle/distance weights, a robust blend, push-pull fill) and
  :func:`texture_result` (a Result with UV meshes and textures)
"""
