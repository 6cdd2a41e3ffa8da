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
#: texture sizes the bake accepts (texels per side)
SIZE_RANGE = (16, 8192)


def check_size(size, what: str = "texture size") -> int:
    """``size`` as an int within :data:`SIZE_RANGE`, else an InputError naming ``what``."""
    lo, hi = SIZE_RANGE
    try:
        s = int(size)
    except (TypeError, ValueError):
        raise InputError(f"{what} must be an integer, got {size!r}") from None
    if s != size or not lo <= s <= hi:
        raise InputError(f"{what} must be an integer in [{lo}, {hi}] texels, got {size!r}")
    return s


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


def layout(vertices, faces, size: int = 1024, padding: int = 2):
    """xatlas' atlas of a triangle mesh: ``(vmap, faces, uv)`` — each split vertex's index in
    ``vertices``, the split faces and uv (N,2) float32 in [0, 1] (v up) for a ``size``² texture."""
    import xatlas

    size = check_size(size)
    v = np.ascontiguousarray(vertices, np.float32)
    f = np.ascontiguousarray(faces, np.uint32)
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
    vmap, faces_out, uv = atlas[0]
    w, h = atlas.width, atlas.height
    # xatlas normalises by the packed atlas' own width/height (≤ size); place it in the size² texture
    # with the same texel pitch, keeping texel centres on texel centres
    uv = np.asarray(uv, np.float64) * np.array([w, h]) / size
    return (np.asarray(vmap, np.int32), np.asarray(faces_out, np.int32),
            np.clip(uv, 0.0, 1.0).astype(np.float32))


def apply_layout(mesh: Mesh, vmap, faces, uv) -> Mesh:
    """``mesh`` split by a layout of its topology (:func:`layout`); colours follow their vertices."""
    vmap = np.asarray(vmap, np.int32)
    colors = mesh.colors[vmap] if mesh.colors is not None else None
    return Mesh(mesh.vertices[vmap], np.asarray(faces, np.int32), colors, uv=np.asarray(uv, np.float32), vmap=vmap)


def unwrap(mesh: Mesh, size: int = 1024, padding: int = 2) -> Mesh:
    """``mesh`` split at UV seams with ``uv`` (N,2) in [0,1] (v up, OpenGL/Blender convention) for a
    ``size`` x ``size`` texture and ``vmap``. Colours follow their vertices."""
    return apply_layout(mesh, *layout(mesh.vertices, mesh.faces, size, padding))


def builtin_hand_template(mesh: Mesh):
    """The rest-pose vertices of the built-in hand (right or left) when ``mesh`` has its topology,
    else None."""
    from hoi_core.hand.numpy_hand import builtin_arrays

    for side in ("right", "left"):
        a = builtin_arrays(side)
        if len(a["template"]) == len(mesh.vertices) and np.array_equal(a["faces"], mesh.faces):
            return a["template"]
    return None


def unwrap_hand(mesh: Mesh, size: int = 1024, padding: int = 2) -> Mesh:
    """A hand with the built-in model's topology gets the atlas of the model's rest pose (the same
    UVs in every frame and every pose, so an artist's texture edits and a sequence's textures line
    up), cached on disk (``$HOI_CACHE_DIR``, else ``$XDG_CACHE_HOME/hoi``, under ``uv/``); any other
    mesh is unwrapped as it is (:func:`unwrap`)."""
    import hashlib

    import xatlas

    f = np.ascontiguousarray(mesh.faces, np.int32)
    key = hashlib.sha1(f.tobytes() + f"{len(mesh.vertices)}|{int(size)}|{int(padding)}|{FILL}|"
                       f"{getattr(xatlas, '__version__', '')}|rest-v1".encode()).hexdigest()[:20]
    path = _cache_dir() / f"hand-{key}.npz"
    try:
        with np.load(path) as z:
            vmap, faces, uv = z["vmap"], z["faces"], z["uv"]
        if (vmap.ndim == 1 and len(vmap) and 0 <= vmap.min() and vmap.max() < len(mesh.vertices)
                and faces.ndim == 2 and faces.shape[1] == 3 and faces.max() < len(vmap)
                and uv.shape == (len(vmap), 2) and np.isfinite(uv).all()):
            return apply_layout(mesh, vmap, faces, uv)
    except (OSError, KeyError, ValueError, EOFError):
        pass
    template = builtin_hand_template(mesh)
    if template is None:
        return unwrap(mesh, size, padding)
    vmap, faces, uv = layout(template, f, size, padding)
    try:
        import io

        from hoi_core import atomic
        buf = io.BytesIO()
        np.savez(buf, vmap=vmap, faces=faces, uv=uv)
        atomic.write_bytes(path, buf.getvalue(), fsync=False)
    except OSError:
        pass   # a read-only cache only costs the next run the unwrap
    return apply_layout(mesh, vmap, faces, uv)


def _cache_dir():
    from hoi_core.data.real import cache_root

    return cache_root() / "uv"
