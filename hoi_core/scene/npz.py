"""Mesh ``.npz`` files with the Python standard library only (format: NumPy ``.npy`` v1.0 members
in a zip; ``numpy.load`` reads them too): :func:`write_mesh_npz`, :func:`read_mesh_npz` and
:func:`mesh_problems`. ``vertices`` (N,3) float32, ``faces`` (F,3) int32, optional ``uv`` (N,2)
float32; NaN/infinite values and face indices out of range are refused. Vendored into the Blender
extension with :mod:`hoi_core.scene.spec` (numpy is used when importable, never required)."""
from __future__ import annotations

import io
import math
import os
import struct
import zipfile

from hoi_core import atomic
from hoi_core.errors import InputError

_DTYPES = {"<f4": ("f", 4), "<i4": ("i", 4), "<f8": ("d", 8), "<i8": ("q", 8)}


def _npy_bytes(rows, dtype: str) -> bytes:
    """.npy v1.0 bytes of a 2-D array given as a list of rows or as a numpy array (used through
    its own methods, so this module never imports numpy)."""
    code, _ = _DTYPES[dtype]
    if hasattr(rows, "astype") and hasattr(rows, "tobytes"):
        shape = tuple(int(n) for n in rows.shape)
        body = rows.astype(dtype).tobytes(order="C")
    else:
        rows = [list(r) for r in rows]
        shape = (len(rows), len(rows[0]) if rows else 0)
        flat = [v for r in rows for v in r]
        body = struct.pack("<%d%s" % (len(flat), code), *flat)
    header = "{'descr': '%s', 'fortran_order': False, 'shape': (%d, %d), }" % (dtype, shape[0], shape[1])
    pad = 63 - (10 + len(header)) % 64
    header = header + " " * pad + "\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header.encode("latin1") + body


def _shape2(a, name: str, cols: int, path) -> tuple[int, int]:
    if hasattr(a, "shape"):
        shp = tuple(int(n) for n in a.shape)
    else:
        if not isinstance(a, (list, tuple)) or any(not isinstance(r, (list, tuple)) for r in a):
            raise InputError(f"{path}: {name} must be a ({'N' if cols != 3 else 'N'},{cols}) array")
        shp = (len(a), cols if all(len(r) == cols for r in a) else -1)
    if len(shp) != 2 or shp[1] != cols or shp[0] == 0:
        raise InputError(f"{path}: {name} must be a non-empty (N,{cols}) array, got shape {shp}")
    return shp


def _flat(a):
    if hasattr(a, "ravel"):
        return a.ravel().tolist()
    return [v for r in a for v in r]


def write_mesh_npz(path, vertices, faces, uv=None) -> None:
    """Write a mesh .npz (``vertices`` float32 (N,3), ``faces`` int32 (F,3), optional ``uv``
    float32 (N,2)) atomically. Accepts lists of rows or numpy arrays. The bytes depend only on
    the arrays (fixed zip timestamps), so the same mesh always gives the same file."""
    nv, _ = _shape2(vertices, "vertices", 3, path)
    _shape2(faces, "faces", 3, path)
    if any(not math.isfinite(c) for c in _flat(vertices)):
        raise InputError(f"{path}: vertices contain NaN or infinity")
    fl = _flat(faces)
    if min(fl) < 0 or max(fl) >= nv:
        raise InputError(f"{path}: face index out of range [0, {nv})")
    members = {"vertices": _npy_bytes(vertices, "<f4"), "faces": _npy_bytes(faces, "<i4")}
    if uv is not None:
        nu, _ = _shape2(uv, "uv", 2, path)
        if nu != nv:
            raise InputError(f"{path}: uv must be (N,2) with N = {nv}, got {nu} rows")
        if any(not math.isfinite(c) for c in _flat(uv)):
            raise InputError(f"{path}: uv contain NaN or infinity")
        members["uv"] = _npy_bytes(uv, "<f4")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for k, v in members.items():
            info = zipfile.ZipInfo(k + ".npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.compress_type = zipfile.ZIP_DEFLATED
            z.writestr(info, v)
    atomic.write_bytes(os.fspath(path), buf.getvalue())


def _parse_npy(data: bytes, name: str, header_only: bool):
    """(descr, shape, data bytes or None) of a .npy member."""
    if data[:6] != b"\x93NUMPY":
        raise ValueError(f"{name}: not a .npy member")
    major = data[6]
    if major == 1:
        hlen = struct.unpack("<H", data[8:10])[0]
        start = 10
    else:
        hlen = struct.unpack("<I", data[8:12])[0]
        start = 12
    import ast
    try:
        header = ast.literal_eval(data[start:start + hlen].decode("latin1"))
        descr, shape = header["descr"], tuple(header["shape"])
    except (ValueError, SyntaxError, TypeError, KeyError, MemoryError, RecursionError):
        raise ValueError(f"{name}: unreadable .npy header") from None
    if header.get("fortran_order"):
        raise ValueError(f"{name}: Fortran-ordered arrays are not supported")
    if descr not in _DTYPES or len(shape) != 2:
        raise ValueError(f"{name}: expected a 2-D {'/'.join(_DTYPES)} array, got {descr} {shape}")
    if header_only:
        return descr, shape, None
    size = _DTYPES[descr][1]
    count = shape[0] * shape[1]
    body = data[start + hlen:start + hlen + count * size]
    if len(body) != count * size:
        raise ValueError(f"{name}: truncated data")
    return descr, shape, body


def _values(descr: str, body: bytes) -> tuple:
    code, size = _DTYPES[descr]
    return struct.unpack("<%d%s" % (len(body) // size, code), body)


def _bad_rows(descr: str, shape, body: bytes, lo=None, hi=None):
    """(rows holding a NaN/infinity or a value outside [lo, hi), min, max) of an array; numpy when
    importable (fast), else the standard library."""
    try:
        import numpy as np
    except ImportError:
        np = None
    if np is not None:
        a = np.frombuffer(body, dtype=descr).reshape(shape)
        ok = np.isfinite(a) if lo is None else (a >= lo) & (a < hi)
        return int((~ok.all(1)).sum()), (a.min().item() if a.size else 0), (a.max().item() if a.size else 0)
    flat, cols = _values(descr, body), shape[1]
    if lo is None:
        try:
            if math.isfinite(math.fsum(flat)):  # the sum of finite values is finite
                return 0, None, None
        except (OverflowError, ValueError):  # inf - inf, or too large a sum
            pass
        return len({i // cols for i, x in enumerate(flat) if not math.isfinite(x)}), None, None
    mn, mx = (min(flat), max(flat)) if flat else (0, 0)
    if lo <= mn and mx < hi:
        return 0, mn, mx
    return len({i // cols for i, x in enumerate(flat) if not lo <= x < hi}), mn, mx


def _value_problems(arrays: dict) -> list[str]:
    """What is wrong with the values of a mesh's arrays ({name: (descr, shape, bytes)}): NaN or
    infinite coordinates, non-integer faces, face indices outside [0, N)."""
    out = []
    vd, (nv, _c), vb = arrays["vertices"]
    bad = _bad_rows(vd, (nv, 3), vb)[0]
    if bad:
        out.append(f"{bad} of {nv} vertices have NaN or infinite coordinates")
    fd, (nf, _c), fb = arrays["faces"]
    if fd[1] != "i":
        out.append(f"faces must be integers, got {fd}")
    else:
        bad, lo, hi = _bad_rows(fd, (nf, 3), fb, 0, nv)
        if bad:
            out.append(f"{bad} of {nf} faces have vertex indices out of range [0, {nv}) (min {lo}, max {hi})")
    if "uv" in arrays:
        ud, shp, ub = arrays["uv"]
        bad = _bad_rows(ud, shp, ub)[0]
        if bad:
            out.append(f"{bad} of {shp[0]} uv rows have NaN or infinite values")
    return out


def _read_npz_arrays(path, header_only: bool) -> dict:
    with zipfile.ZipFile(os.fspath(path)) as z:
        names = set(z.namelist())
        out = {}
        for k in ("vertices", "faces", "uv"):
            if k + ".npy" not in names:
                if k == "uv":
                    continue
                raise ValueError(f"missing array {k!r}")
            out[k] = _parse_npy(z.read(k + ".npy"), k, header_only)
    shp = {k: v[1] for k, v in out.items()}
    if shp["vertices"][1] != 3 or shp["faces"][1] != 3 or shp["vertices"][0] == 0 or shp["faces"][0] == 0:
        raise ValueError(f"vertices must be (N,3), faces (F,3), both non-empty; got {shp['vertices']}, {shp['faces']}")
    if "uv" in shp and shp["uv"] != (shp["vertices"][0], 2):
        raise ValueError(f"uv must be ({shp['vertices'][0]}, 2), got {shp['uv']}")
    return out


def mesh_problems(path) -> list[str]:
    """Everything wrong with the mesh .npz at ``path`` (empty list: a valid mesh): unreadable file,
    missing arrays, shapes, NaN/infinite values, non-integer or out-of-range face indices."""
    try:
        arrays = _read_npz_arrays(path, header_only=False)
    except (ValueError, OSError, zipfile.BadZipFile, KeyError, EOFError, NotImplementedError) as e:
        return [str(e) or type(e).__name__]
    return _value_problems(arrays)


def read_mesh_npz(path, header_only: bool = False) -> dict:
    """Read a mesh .npz with the standard library: dict of lists of rows (or shapes when
    ``header_only``). Raises ValueError when the file is not a valid mesh (shapes; and, unless
    ``header_only``, NaN/infinite values or face indices out of range)."""
    arrays = _read_npz_arrays(path, header_only)
    if header_only:
        return {k: shape for k, (_d, shape, _f) in arrays.items()}
    problems = _value_problems(arrays)
    if problems:
        raise ValueError("; ".join(problems))
    out = {}
    for k, (descr, (n, c), body) in arrays.items():
        flat = _values(descr, body)
        out[k] = [list(flat[i * c:(i + 1) * c]) for i in range(n)]
    return out
