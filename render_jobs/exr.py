"""OpenEXR reading and writing with numpy and the standard library only.

Blender's Python ships no OpenEXR bindings, so the renderer reads the multilayer EXR that Cycles
writes and writes the dataset's ``depth.exr`` / ``normal.exr`` itself. Supported: scanline images,
single- and multi-part files, NONE / ZIPS / ZIP compression, HALF / FLOAT / UINT channels. That
covers what Blender writes with ``exr_codec`` NONE or ZIP and what :func:`write` produces; anything
else (tiled, deep, PIZ, ...) raises :class:`ExrError` naming the file and the feature.

Arrays are (H, W) float32 (UINT channels: uint32), row 0 at the top of the image.
"""
from __future__ import annotations

import os
import struct
import zlib

import numpy as np

MAGIC = 20000630
_NONE, _RLE, _ZIPS, _ZIP = 0, 1, 2, 3
_LINES = {_NONE: 1, _ZIPS: 1, _ZIP: 16}
_DTYPES = {0: np.dtype("<u4"), 1: np.dtype("<f2"), 2: np.dtype("<f4")}
_PT_OF = {np.dtype("float32"): 2, np.dtype("float16"): 1, np.dtype("uint32"): 0}
_MULTIPART = 0x1000
_TILED = 0x200
_DEEP = 0x800


class ExrError(ValueError):
    """A file that is not an EXR this module can read (names the file and the reason)."""


# --------------------------------------------------------------------------------------- reading
def _cstr(buf: bytes, pos: int) -> tuple[str, int]:
    end = buf.index(b"\0", pos)
    return buf[pos:end].decode("latin-1"), end + 1


def _parse_chlist(raw: bytes) -> list[tuple[str, int, int, int]]:
    chans, pos = [], 0
    while pos < len(raw) and raw[pos] != 0:
        name, pos = _cstr(raw, pos)
        ptype, _lin, xs, ys = struct.unpack_from("<iB3xii", raw, pos)
        pos += 16
        chans.append((name, ptype, xs, ys))
    return chans


def _parse_header(buf: bytes, pos: int) -> tuple[dict, int]:
    attrs: dict = {}
    while True:
        if buf[pos] == 0:
            return attrs, pos + 1
        name, pos = _cstr(buf, pos)
        typ, pos = _cstr(buf, pos)
        (size,) = struct.unpack_from("<i", buf, pos)
        pos += 4
        raw = buf[pos:pos + size]
        pos += size
        if typ == "chlist":
            attrs[name] = _parse_chlist(raw)
        elif typ == "compression":
            attrs[name] = raw[0]
        elif typ == "box2i":
            attrs[name] = struct.unpack("<4i", raw)
        elif typ == "int":
            attrs[name] = struct.unpack("<i", raw)[0]
        elif typ == "string":
            attrs[name] = raw.decode("utf-8", "replace")
        else:
            attrs[name] = raw


def _undo_zip(data: bytes, expected: int) -> bytes:
    raw = np.frombuffer(zlib.decompress(data), dtype=np.uint8)
    if raw.size != expected:
        raise ExrError(f"ZIP block has {raw.size} bytes, expected {expected}")
    d = raw.astype(np.int64)
    d[1:] -= 128
    t = (np.cumsum(d) & 0xFF).astype(np.uint8)
    out = np.empty_like(t)
    half = (t.size + 1) // 2
    out[0::2] = t[:half]
    out[1::2] = t[half:]
    return out.tobytes()


def read_parts(path: str | os.PathLike) -> list[dict]:
    """All parts of an EXR file: ``[{"name": part name or "", "channels": {name: (H,W) array}}]``."""
    path = os.fspath(path)
    with open(path, "rb") as f:
        buf = f.read()
    if len(buf) < 8 or struct.unpack_from("<i", buf, 0)[0] != MAGIC:
        raise ExrError(f"{path}: not an OpenEXR file")
    (flags,) = struct.unpack_from("<i", buf, 4)
    if flags & (_TILED | _DEEP):
        raise ExrError(f"{path}: tiled or deep EXR is not supported")
    multipart = bool(flags & _MULTIPART)
    pos = 8
    headers = []
    if multipart:
        while buf[pos] != 0:
            h, pos = _parse_header(buf, pos)
            headers.append(h)
        pos += 1
    else:
        h, pos = _parse_header(buf, pos)
        headers.append(h)
    layouts = []
    for h in headers:
        if h.get("type", "scanlineimage") != "scanlineimage":
            raise ExrError(f"{path}: part type {h.get('type')!r} is not supported")
        comp = h["compression"]
        if comp not in _LINES:
            raise ExrError(f"{path}: compression {comp} is not supported (use NONE or ZIP)")
        x0, y0, x1, y1 = h["dataWindow"]
        w, hgt = x1 - x0 + 1, y1 - y0 + 1
        for name, _pt, xs, ys in h["channels"]:
            if xs != 1 or ys != 1:
                raise ExrError(f"{path}: sub-sampled channel {name!r} is not supported")
        n_chunks = h.get("chunkCount", -(-hgt // _LINES[comp]))
        offsets = np.frombuffer(buf, dtype="<u8", count=n_chunks, offset=pos)
        pos += 8 * n_chunks
        layouts.append((h, comp, w, hgt, y0, offsets))
    parts = []
    for idx, (h, comp, w, hgt, y0, offsets) in enumerate(layouts):
        chans = h["channels"]
        row_bytes = sum(_DTYPES[pt].itemsize for _n, pt, _x, _y in chans) * w
        out = {name: np.zeros((hgt, w), dtype=np.float32 if pt else np.uint32)
               for name, pt, _x, _y in chans}
        for off in offsets:
            p = int(off)
            if multipart:
                (part_no,) = struct.unpack_from("<i", buf, p)
                if part_no != idx:
                    raise ExrError(f"{path}: chunk of part {part_no} in the table of part {idx}")
                p += 4
            y, size = struct.unpack_from("<ii", buf, p)
            p += 8
            n_lines = min(_LINES[comp], y0 + hgt - y)
            expected = row_bytes * n_lines
            data = buf[p:p + size]
            if comp != _NONE and size < expected:
                data = _undo_zip(data, expected)
            if len(data) != expected:
                raise ExrError(f"{path}: truncated chunk at line {y}")
            pos_c = 0
            for line in range(n_lines):
                r = y - y0 + line
                for name, pt, _x, _y in chans:
                    dt = _DTYPES[pt]
                    nb = dt.itemsize * w
                    out[name][r] = np.frombuffer(data, dtype=dt, count=w, offset=pos_c)
                    pos_c += nb
        parts.append({"name": h.get("name", ""), "channels": out})
    return parts


def read_channels(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """All channels of all parts in one dict (multi-part names are already unique in Blender files)."""
    chans: dict[str, np.ndarray] = {}
    for part in read_parts(path):
        chans.update(part["channels"])
    return chans


# --------------------------------------------------------------------------------------- writing
def _attr(name: str, typ: str, value: bytes) -> bytes:
    return name.encode() + b"\0" + typ.encode() + b"\0" + struct.pack("<i", len(value)) + value


def _do_zip(raw: bytes) -> bytes:
    b = np.frombuffer(raw, dtype=np.uint8)
    t = np.concatenate([b[0::2], b[1::2]]).astype(np.int16)
    d = t.copy()
    d[1:] = (t[1:] - t[:-1] + 128) & 0xFF
    return zlib.compress(d.astype(np.uint8).tobytes(), 4)


def write(path: str | os.PathLike, channels: dict[str, np.ndarray], compression: str = "ZIP") -> None:
    """Write a single-part scanline EXR with the given channels (same (H, W), float32/float16/uint32).

    Written to ``path + ".tmp"`` then moved into place, so a reader never sees half a file.
    """
    path = os.fspath(path)
    if not channels:
        raise ExrError(f"{path}: no channels to write")
    comp = {"NONE": _NONE, "ZIP": _ZIP}[compression]
    names = sorted(channels)
    arrays = []
    shape = None
    for n in names:
        a = np.asarray(channels[n])
        if a.dtype == np.float64:
            a = a.astype(np.float32)
        if a.ndim != 2 or a.dtype not in _PT_OF:
            raise ExrError(f"{path}: channel {n!r} must be 2-D float32/float16/uint32, got {a.dtype} {a.shape}")
        if shape is None:
            shape = a.shape
        elif a.shape != shape:
            raise ExrError(f"{path}: channel {n!r} has shape {a.shape}, expected {shape}")
        arrays.append(np.ascontiguousarray(a.astype(a.dtype.newbyteorder("<"))))
    hgt, w = shape
    chl = b"".join(n.encode() + b"\0" + struct.pack("<iB3xii", _PT_OF[a.dtype.newbyteorder("=")], 0, 1, 1)
                   for n, a in zip(names, arrays)) + b"\0"
    header = b"".join([
        _attr("channels", "chlist", chl),
        _attr("compression", "compression", bytes([comp])),
        _attr("dataWindow", "box2i", struct.pack("<4i", 0, 0, w - 1, hgt - 1)),
        _attr("displayWindow", "box2i", struct.pack("<4i", 0, 0, w - 1, hgt - 1)),
        _attr("lineOrder", "lineOrder", b"\0"),
        _attr("pixelAspectRatio", "float", struct.pack("<f", 1.0)),
        _attr("screenWindowCenter", "v2f", struct.pack("<2f", 0.0, 0.0)),
        _attr("screenWindowWidth", "float", struct.pack("<f", 1.0)),
    ]) + b"\0"
    lines = _LINES[comp]
    n_chunks = -(-hgt // lines)
    chunks = []
    for c in range(n_chunks):
        y = c * lines
        rows = slice(y, min(y + lines, hgt))
        raw = b"".join(b"".join(a[r].tobytes() for a in arrays) for r in range(rows.start, rows.stop))
        data = raw
        if comp == _ZIP:
            z = _do_zip(raw)
            if len(z) < len(raw):
                data = z
        chunks.append(struct.pack("<ii", y, len(data)) + data)
    start = 8 + len(header) + 8 * n_chunks
    offsets, acc = [], start
    for ch in chunks:
        offsets.append(acc)
        acc += len(ch)
    blob = (struct.pack("<ii", MAGIC, 2) + header + np.asarray(offsets, dtype="<u8").tobytes()
            + b"".join(chunks))
    from hoi_core import atomic   # standard library only, like this module

    atomic.write_bytes(path, blob, fsync=False)
