"""UV atlases with xatlas (https://github.com/jpcy/xatlas, Python bindings ``xatlas``).

xatlas segments a mesh into charts, parameterises each with low distortion and packs them into a
square atlas of ``size`` texels with ``padding`` texels between charts (so bilinear filtering and
mip-mapping do not bleed one chart's colour into another). Vertices on chart boundaries are split;
the returned :class:`~hoi_core.result.Mesh` keeps each new vertex's original index in ``vmap``.
"""
from __future__ import annotations

import numpy as np

from hoi_core.errors import InputError
from hoi_core.result import Mesh

#: fraction of the texture the charts' area is scaled to (before packing)
FILL = 0.45


def _generate(xatlas, v, f, texels_per_unit: float, size: int, padding: int):
    atlas = xatlas.Atlas()
    atlas.add_mesh(v, f)
    pack = xatlas.PackOptions()
    pack.resolution = size
    pack.padding = int(padding)
    pack.bilinear = True
    pack.texels_per_unit = float(texels_per_unit)
    atlas.generate(xatlas.ChartOptions(), pack)
    return atlas


def unwrap(mesh: Mesh, size: int = 1024, padding: int = 2) -> Mesh:
    """``mesh`` split at UV seams with ``uv`` (N,2) in [0,1] (v up, OpenGL/Blender convention) for a
    ``size`` x ``size`` texture and ``vmap``. Colours follow their vertices."""
    import xatlas

    size = int(size)
    if size < 16:
        raise InputError(f"texture size must be at least 16 texels, got {size}")
    v = np.ascontiguousarray(mesh.vertices, np.float32)
    f = np.ascontiguousarray(mesh.faces, np.uint32)
    if not len(f):
        raise InputError("cannot unwrap a mesh without faces")
    # texels per metre so the charts fill about 45 % of the square (xatlas' packing then reaches ~50 %
    # utilisation; its own default, texels_per_unit 0, packs into a far smaller rectangle); one
    # chart computation when that fits, a smaller scale when the charts overflow into a second atlas
    d = v[f].astype(np.float64)
    area = 0.5 * np.linalg.norm(np.cross(d[:, 1] - d[:, 0], d[:, 2] - d[:, 0]), axis=1).sum()
    if not area > 0:
        raise InputError("cannot unwrap a mesh whose faces have no area")
    tpu = size * np.sqrt(FILL / area)
    for _ in range(8):
        atlas = _generate(xatlas, v, f, tpu, size, padding)
        if atlas.atlas_count == 1 and max(atlas.width, atlas.height) <= size:
            break
        tpu *= 0.9
    else:
        atlas = _generate(xatlas, v, f, 0.0, size, padding)   # xatlas' own (smaller) scale
    vmap, faces, uv = atlas[0]
    w, h = atlas.width, atlas.height
    uv = np.asarray(uv, np.float64)
    # xatlas normalises by the packed atlas' own width/height (≤ size); place it in the size² texture
    # with the same texel pitch, keeping texel centres on texel centres
    uv = uv * np.array([w, h]) / size
    vmap = np.asarray(vmap, np.int64)
    colors = mesh.colors[vmap] if mesh.colors is not None else None
    return Mesh(mesh.vertices[vmap], np.asarray(faces, np.int32), colors,
                uv=np.clip(uv, 0.0, 1.0).astype(np.float32), vmap=vmap.astype(np.int32))
