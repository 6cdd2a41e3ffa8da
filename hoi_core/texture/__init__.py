"""Textures for reconstructed meshes (docs/texture.md).

- :mod:`hoi_core.texture.atlas` — :func:`unwrap`: a UV atlas with xatlas (charts packed with padding);
  :func:`unwrap_hand`: the built-in hand's one rest-pose layout, cached on disk
- :mod:`hoi_core.texture.bake`  — :func:`bake` colours per texel from calibrated views (visibility
  against every mesh of the scene, view-angle/distance weights, a robust blend, push-pull fill) and
  :func:`texture_result` (a Result with UV meshes and textures)
- :mod:`hoi_core.texture.export` — :func:`write_glb` / :func:`read_glb`: the parts as a textured glTF binary
"""
