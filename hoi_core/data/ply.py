"""The project's one PLY reader (standard library + numpy; vendored into the Blender extension).

Reads what ``render_jobs/writer.py write_ply`` writes (a dataset frame's ``meshes/*.ply``:
binary little-endian, ``float x, y, z`` vertices, ``uchar``-counted ``int`` triangles) and the
other common PLY forms: ASCII and big-endian bodies, any scalar types of the PLY spec, optional
``red, green, blue[, alpha]`` vertex colours, polygon faces (fan-triangulated) as a
``vertex_indices`` / ``vertex_index`` list. Users: :func:`hoi_core.data.reader.read_ply`,
:func:`hoi_core.result.read_ply`, ``hoi dataset sdf`` and ``hoi dataset check``.

Every problem is a :class:`PlyError` naming the file and what is wrong (unknown property type,
non-integer count, truncated body, ...), never a ``KeyError`` or numpy's "buffer is smaller".
:func:`mesh_issues` names what makes parsed arrays unusable as a triangle mesh (no vertices or
faces, NaN/inf vertices, face indices out of range); ``read_ply(check=True)`` raises the first.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

TYPES = {   # PLY scalar type names (both spellings) -> numpy kind
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1", "short": "i2", "int16": "i2",
    "ushort": "u2", "uint16": "u2", "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
FORMATS = ("ascii", "binary_little_endian", "binary_big_endian")
FACE_LISTS = ("vertex_indices", "vertex_index")
_KNOWN = "char, uchar, short, ushort, int, uint, float, double or int8 ... float64"


class PlyError(InputError):
    """A PLY file that cannot be read; ``path`` and ``reason`` hold the two halves of the message."""

    def __init__(self, path, reason: str):
        self.path, self.reason = str(path), reason
        super().__init__(f"{path}: {reason}")


@dataclass
class Ply:
    vertices: np.ndarray             # (N, 3) float64
    faces: np.ndarray                # (F, 3) int64 (polygons fan-triangulated)
    colors: np.ndarray | None = None  # (N, 3|4) uint8, when the vertices have red/green/blue
    trailing: str = ""               # what follows the last element ("" or e.g. "43683 bytes")


@dataclass
class _Element:
    name: str
    count: int
    props: list                      # (name, numpy kind) or (name, "list", count kind, item kind)


def _header(data: bytes, path) -> tuple[str, list[_Element], int]:
    """(format, elements, offset of the body)."""
    if not data.startswith(b"ply"):
        raise PlyError(path, "not a PLY file (it does not start with 'ply')")
    end = data.find(b"end_header")
    if end < 0:
        raise PlyError(path, "no end_header line (truncated or not a PLY file)")
    nl = data.find(b"\n", end)
    body = len(data) if nl < 0 else nl + 1
    lines = data[:end].decode("ascii", "replace").splitlines()
    fmt, elements = None, []
    for n, line in enumerate(lines[1:], 2):
        tok = line.split()
        where = f"header line {n} ({line.strip()!r})"
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            if len(tok) != 3 or tok[1] not in FORMATS:
                raise PlyError(path, f"{where}: unsupported format (known: {', '.join(FORMATS)})")
            fmt = tok[1]
        elif tok[0] == "element":
            if len(tok) != 3:
                raise PlyError(path, f"{where}: expected 'element NAME COUNT'")
            if not tok[2].isdigit():
                raise PlyError(path, f"{where}: element {tok[1]} count {tok[2]!r} is not a non-negative integer")
            elements.append(_Element(tok[1], int(tok[2]), []))
        elif tok[0] == "property":
            if not elements:
                raise PlyError(path, f"{where}: property before any element")
            if len(tok) >= 2 and tok[1] == "list":
                if len(tok) != 5:
                    raise PlyError(path, f"{where}: expected 'property list COUNT_TYPE ITEM_TYPE NAME'")
                for t in (tok[2], tok[3]):
                    if t not in TYPES:
                        raise PlyError(path, f"{where}: unknown property type {t!r} (PLY types: {_KNOWN})")
                    if TYPES[t][0] == "f":
                        raise PlyError(path, f"{where}: list count and item types must be integers, got {t!r}")
                elements[-1].props.append((tok[4], "list", TYPES[tok[2]], TYPES[tok[3]]))
            else:
                if len(tok) != 3:
                    raise PlyError(path, f"{where}: expected 'property TYPE NAME'")
                if tok[1] not in TYPES:
                    raise PlyError(path, f"{where}: unknown property type {tok[1]!r} (PLY types: {_KNOWN})")
                elements[-1].props.append((tok[2], TYPES[tok[1]]))
        else:
            raise PlyError(path, f"{where}: unknown header keyword {tok[0]!r}")
    if fmt is None:
        raise PlyError(path, "no 'format' line in the header")
    return fmt, elements, body


def _truncated(path, el: _Element, row: int | None = None) -> PlyError:
    at = f" (row {row} of {el.count})" if row is not None else f" ({el.count} rows)"
    return PlyError(path, f"truncated: the file ends inside element {el.name!r}{at}")


def _binary_element(body: bytes, pos: int, el: _Element, endian: str, path) -> tuple[dict, int]:
    """{property name: array} of one element of a binary body, and the position after it."""
    if not el.props:
        return {}, pos
    # every row has the same layout when each list has the first row's length (the usual case)
    fields, lens, p = [], {}, pos
    for k, prop in enumerate(el.props):
        if prop[1] == "list":
            cdt = np.dtype(endian + prop[2])
            if el.count and p + cdt.itemsize > len(body):
                raise _truncated(path, el, 0)
            n = max(int(np.frombuffer(body, cdt, 1, p)[0]), 0) if el.count else 0
            idt = np.dtype(endian + prop[3])
            if el.count and p + cdt.itemsize + idt.itemsize * n > len(body):
                raise _truncated(path, el, 0)
            fields += [(f"n{k}", cdt), (f"p{k}", idt, (n,))]
            lens[k] = n
            p += cdt.itemsize + idt.itemsize * n
        else:
            dt = np.dtype(endian + prop[1])
            fields.append((f"p{k}", dt))
            p += dt.itemsize
    dt = np.dtype(fields)
    if pos + dt.itemsize * el.count <= len(body):
        rec = np.frombuffer(body, dt, el.count, pos)
        if all((rec[f"n{k}"] == n).all() for k, n in lens.items()):
            out = {prop[0]: rec[f"p{k}"] for k, prop in enumerate(el.props)}
            return out, pos + dt.itemsize * el.count
    elif not lens:
        raise _truncated(path, el)
    # rows of different lengths: row by row
    cols: dict = {prop[0]: [] for prop in el.props}
    for r in range(el.count):
        for prop in el.props:
            if prop[1] == "list":
                cdt, idt = np.dtype(endian + prop[2]), np.dtype(endian + prop[3])
                if pos + cdt.itemsize > len(body):
                    raise _truncated(path, el, r)
                n = int(np.frombuffer(body, cdt, 1, pos)[0])
                pos += cdt.itemsize
                if n < 0 or pos + idt.itemsize * n > len(body):
                    raise _truncated(path, el, r)
                cols[prop[0]].append(np.frombuffer(body, idt, n, pos).astype(np.int64))
                pos += idt.itemsize * n
            else:
                d = np.dtype(endian + prop[1])
                if pos + d.itemsize > len(body):
                    raise _truncated(path, el, r)
                cols[prop[0]].append(np.frombuffer(body, d, 1, pos)[0])
                pos += d.itemsize
    return {k: (v if any(p[0] == k and p[1] == "list" for p in el.props) else np.asarray(v))
            for k, v in cols.items()}, pos


def _ascii_element(tokens: list, pos: int, el: _Element, path) -> tuple[dict, int]:
    def number(t, kind, r):
        try:
            return float(t) if kind[0] == "f" else int(t)
        except ValueError:
            raise PlyError(path, f"element {el.name!r} row {r}: {t.decode('ascii', 'replace')!r} is not "
                                 f"{'a number' if kind[0] == 'f' else 'an integer'}") from None

    if all(prop[1] != "list" for prop in el.props):
        need = el.count * len(el.props)
        if pos + need > len(tokens):
            raise _truncated(path, el)
        flat = [number(t, "f", i // max(len(el.props), 1)) for i, t in enumerate(tokens[pos:pos + need])]
        a = np.asarray(flat, np.float64).reshape(el.count, len(el.props))
        return {prop[0]: a[:, k] for k, prop in enumerate(el.props)}, pos + need
    cols: dict = {prop[0]: [] for prop in el.props}
    for r in range(el.count):
        for prop in el.props:
            if pos >= len(tokens):
                raise _truncated(path, el, r)
            if prop[1] == "list":
                n = number(tokens[pos], "i", r)
                pos += 1
                if n < 0 or pos + n > len(tokens):
                    raise _truncated(path, el, r)
                cols[prop[0]].append(np.asarray([number(t, "i", r) for t in tokens[pos:pos + n]], np.int64))
                pos += n
            else:
                cols[prop[0]].append(number(tokens[pos], prop[1], r))
                pos += 1
    return {k: (v if any(p[0] == k and p[1] == "list" for p in el.props) else np.asarray(v, np.float64))
            for k, v in cols.items()}, pos


def _triangles(polys, path) -> np.ndarray:
    """(F, 3) int64 triangles from a (F, n) array or a list of index arrays (fan triangulation)."""
    if isinstance(polys, np.ndarray) and polys.ndim == 2:
        n = polys.shape[1]
        if len(polys) and n < 3:
            raise PlyError(path, f"faces have {n} vertex indices; a face needs at least 3")
        p = polys.astype(np.int64)
        if n == 3:
            return p
        return np.concatenate([np.stack([p[:, 0], p[:, k], p[:, k + 1]], 1) for k in range(1, n - 1)]
                              or [np.zeros((0, 3), np.int64)])
    tris = []
    for i, p in enumerate(polys):
        if len(p) < 3:
            raise PlyError(path, f"face {i} has {len(p)} vertex indices; a face needs at least 3")
        tris += [(p[0], p[k], p[k + 1]) for k in range(1, len(p) - 1)]
    return np.asarray(tris, np.int64).reshape(-1, 3)


def mesh_issues(vertices: np.ndarray, faces: np.ndarray) -> list[tuple[str, str]]:
    """What makes (vertices, faces) unusable as a triangle mesh, as (code, message) pairs: ``empty-mesh``
    (no vertices or no faces), ``nan`` (non-finite vertices), ``bad-faces`` (indices out of range).
    The codes are ``hoi dataset check``'s."""
    v, f = np.asarray(vertices), np.asarray(faces)
    out = []
    if len(v) == 0 or len(f) == 0:
        out.append(("empty-mesh", f"{len(v)} vertices, {len(f)} faces: a mesh needs both"))
    bad = int((~np.isfinite(v)).any(axis=1).sum()) if v.size else 0
    if bad:
        out.append(("nan", f"{bad} of {len(v)} vertices have NaN or infinite coordinates"))
    if f.size and (f.min() < 0 or f.max() >= len(v)):
        n = int(((f < 0) | (f >= len(v))).any(axis=1).sum())
        out.append(("bad-faces", f"{n} of {len(f)} faces index vertices outside [0, {len(v)})"))
    return out


def read_ply(path, check: bool = True) -> Ply:
    """Parse a PLY file; raises :class:`PlyError` (an ``InputError``) naming the file.

    ``check``: also raise on the first of :func:`mesh_issues` (no vertices or faces, NaN/inf
    vertices, face indices out of range). Data after the last element is ignored by the reader and
    returned as ``Ply.trailing`` (``hoi dataset check`` reports it: the renderer writes none).
    """
    try:
        with open(path, "rb") as f:
            data = f.read()
    except FileNotFoundError:
        raise PlyError(path, "missing") from None
    except OSError as e:
        raise PlyError(path, f"cannot read ({e.strerror or e})") from None
    fmt, elements, start = _header(data, path)
    body = memoryview(data)[start:]
    columns = {}
    if fmt == "ascii":
        tokens, pos = bytes(body).split(), 0
        for el in elements:
            columns[el.name], pos = _ascii_element(tokens, pos, el, path)
        trailing = f"{len(tokens) - pos} values" if pos < len(tokens) else ""
    else:
        endian, pos = (">" if fmt == "binary_big_endian" else "<"), 0
        for el in elements:
            columns[el.name], pos = _binary_element(body, pos, el, endian, path)
        trailing = f"{len(body) - pos} bytes" if pos < len(body) else ""
    vel = next((e for e in elements if e.name == "vertex"), None)
    if vel is None:
        raise PlyError(path, "no 'element vertex' in the header")
    vcols = columns["vertex"]
    kinds = {p[0]: p[1] for p in vel.props}
    missing = [c for c in "xyz" if c not in vcols or kinds[c] == "list"]
    if missing:
        raise PlyError(path, f"vertices lack scalar properties {', '.join(missing)}")
    vertices = np.stack([np.asarray(vcols[c], np.float64) for c in "xyz"], 1).reshape(-1, 3)
    colors = None
    cn = [c for c in ("red", "green", "blue", "alpha") if c in vcols and kinds[c] != "list"]
    if cn[:3] == ["red", "green", "blue"] and vel.count:
        c = np.stack([np.asarray(vcols[n], np.float64) for n in cn], 1)
        if kinds["red"][0] == "f":
            c = c * 255.0                # float colours in [0, 1]
        colors = np.clip(np.rint(np.nan_to_num(c)), 0, 255).astype(np.uint8)
    faces = np.zeros((0, 3), np.int64)
    fel = next((e for e in elements if e.name == "face"), None)
    if fel is not None:
        key = next((p[0] for p in fel.props if p[0] in FACE_LISTS and p[1] == "list"), None)
        if key is None:
            raise PlyError(path, f"faces lack a {' or '.join(FACE_LISTS)} list property")
        faces = _triangles(columns["face"][key], path)
    if check:
        issues = mesh_issues(vertices, faces)
        if issues:
            raise PlyError(path, issues[0][1])
    return Ply(vertices, faces, colors, trailing)
