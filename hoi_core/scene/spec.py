"""SceneSpec: the plain-data description of one hand-object interaction frame (version 1).

This module is the seam between planning (``hoi_core``) and rendering (``render_jobs`` inside
Blender). It uses only the Python standard library so that a stock Blender (no numpy needed,
though Blender has it) can import it: ``from hoi_core.scene import spec``.

A SceneSpec is a JSON object (``dict``)::

    version  1
    id       str                      frame id, e.g. "000042"
    seed     int                      the seed the frame was sampled from
    hand     {model "builtin"|"mano", side "right"|"left", global_orient[3], hand_pose[45],
              betas[10], transl[3], mesh (path relative to the spec file; mesh in the hand frame h),
              wTh 4x4, joints_h [21][3] (hand frame), material}
    object   {category, id, mesh (object frame o), wTo 4x4, material}
    distractors [{category, id, mesh, wTo, material}]
    table    {wTt 4x4 (table top: plane z = 0 of frame t, normal +z), size [x, y], material} | null
    lights   [{type "AREA"|"POINT"|"SUN"|"SPOT", wTl 4x4 (the light looks down its -z), energy,
              color[3], size}]
    world    {color[3], strength, image (optional, "skimage:<name>" or null)}
    cameras  [{name, width, height, K 3x3 (OpenCV, pixels), cTw 4x4 (world -> OpenCV camera)}]
    render   {samples, denoise, seed}
    meta     optional free-form JSON object (planning information, grasp quality, ...)

Material: {base_color[3] (linear RGB in [0, 1]), roughness, metallic,
texture: null | {kind "noise"|"checker"|"wave"|"image", image "skimage:<name>" (kind "image"
only), scale, color2[3]}}.

Meshes are ``.npz`` files with ``vertices`` (N,3) float32, ``faces`` (F,3) int32 and optional
``uv`` (N,2) float32. :func:`write_mesh_npz` / :func:`read_mesh_npz` read and write them with the
standard library only (``numpy.load`` reads them too); both refuse NaN/infinite values and face
indices out of range, and :func:`mesh_problems` lists what is wrong with a file.

``validate(d)`` returns a normalised copy (plain lists, floats) or raises :class:`SpecError`
naming the field path (``cameras[3].K``). ``load``/``save`` wrap it; ``save`` is atomic.
Full reference: docs/scene-spec.md.
"""
from __future__ import annotations

import io
import json
import math
import os
import struct
import zipfile

from hoi_core.errors import InputError

VERSION = 1

HAND_MODELS = ("builtin", "mano")
HAND_SIDES = ("right", "left")
LIGHT_TYPES = ("AREA", "POINT", "SUN", "SPOT")
TEXTURE_KINDS = ("noise", "checker", "wave", "image")
#: scikit-image sample images bundled with the wheel (no download needed), usable as
#: ``"skimage:<name>"`` textures and world backgrounds (names of ``skimage.data`` functions).
SKIMAGE_IMAGES = (
    "astronaut", "brick", "camera", "cat", "checkerboard", "chelsea", "clock", "coffee", "coins",
    "colorwheel", "grass", "gravel", "hubble_deep_field", "immunohistochemistry", "logo", "moon",
    "page", "retina", "rocket", "text",
)
N_JOINTS = 21
RIGID_TOL = 1e-4  # max deviation of R^T R from I and of the last row from (0,0,0,1)


class SpecError(InputError):
    """An invalid SceneSpec. ``field`` is the path of the offending field (``cameras[3].K``),
    ``path`` the spec file when known."""

    def __init__(self, field: str, message: str, path: str | None = None):
        self.field = field
        self.message = message
        self.path = path
        where = f"{path}: " if path else ""
        super().__init__(f"{where}{field or '<spec>'}: {message}")


# --------------------------------------------------------------------------------------------
# validation helpers (each takes the field path for its error message)

def _plain(x):
    """numpy arrays/scalars and tuples -> plain lists / Python numbers (no numpy import)."""
    if isinstance(x, dict):
        return {str(k): _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if hasattr(x, "tolist") and not isinstance(x, (str, bytes)):
        return _plain(x.tolist())
    return x


def _is_number(x) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool)


def _num(x, field: str, lo: float | None = None, hi: float | None = None,
         lo_open: bool = False) -> float:
    if not _is_number(x):
        raise SpecError(field, f"expected a number, got {type(x).__name__} {x!r}")
    x = float(x)
    if not math.isfinite(x):
        raise SpecError(field, f"must be finite, got {x}")
    if lo is not None and (x < lo or (lo_open and x <= lo)):
        raise SpecError(field, f"must be {'>' if lo_open else '>='} {lo}, got {x}")
    if hi is not None and x > hi:
        raise SpecError(field, f"must be <= {hi}, got {x}")
    return x


def _int(x, field: str, lo: int | None = None) -> int:
    if not isinstance(x, int) or isinstance(x, bool):
        if isinstance(x, float) and x.is_integer() and math.isfinite(x):
            x = int(x)
        else:
            raise SpecError(field, f"expected an integer, got {type(x).__name__} {x!r}")
    if lo is not None and x < lo:
        raise SpecError(field, f"must be >= {lo}, got {x}")
    return x


def _str(x, field: str, choices=None) -> str:
    if not isinstance(x, str) or not x:
        raise SpecError(field, f"expected a non-empty string, got {x!r}")
    if choices is not None and x not in choices:
        raise SpecError(field, f"must be one of {', '.join(choices)}; got {x!r}")
    return x


def _bool(x, field: str) -> bool:
    if not isinstance(x, bool):
        raise SpecError(field, f"expected true or false, got {x!r}")
    return x


def _vec(x, n: int, field: str, lo=None, hi=None) -> list[float]:
    if not isinstance(x, list):
        raise SpecError(field, f"expected a list of {n} numbers, got {type(x).__name__}")
    if len(x) != n:
        raise SpecError(field, f"expected {n} numbers, got {len(x)}")
    return [_num(v, f"{field}[{i}]", lo, hi) for i, v in enumerate(x)]


def _mat(x, rows: int, cols: int, field: str) -> list[list[float]]:
    if not isinstance(x, list) or len(x) != rows or not all(isinstance(r, list) for r in x):
        got = f"{len(x)} rows" if isinstance(x, list) else type(x).__name__
        raise SpecError(field, f"expected a {rows}x{cols} matrix (list of rows), got {got}")
    out = []
    for i, r in enumerate(x):
        if len(r) != cols:
            raise SpecError(field, f"expected a {rows}x{cols} matrix, row {i} has {len(r)} entries")
        out.append([_num(v, f"{field}[{i}][{j}]") for j, v in enumerate(r)])
    return out


def _rigid(x, field: str) -> list[list[float]]:
    """A 4x4 rigid transform: orthonormal rotation with det +1, last row (0, 0, 0, 1)."""
    m = _mat(x, 4, 4, field)
    if any(abs(m[3][j] - (0.0, 0.0, 0.0, 1.0)[j]) > RIGID_TOL for j in range(4)):
        raise SpecError(field, f"last row must be [0, 0, 0, 1], got {m[3]}")
    r = [row[:3] for row in m[:3]]
    for i in range(3):
        for j in range(3):
            d = sum(r[k][i] * r[k][j] for k in range(3)) - (1.0 if i == j else 0.0)
            if abs(d) > RIGID_TOL:
                raise SpecError(field, "rotation part is not orthonormal (R^T R != I); "
                                       "scale belongs in the mesh, not the transform")
    if _det3(r) < 0:
        raise SpecError(field, "rotation part has determinant -1 (a reflection)")
    return m


def _keys(d, field: str, required, optional=()) -> None:
    if not isinstance(d, dict):
        raise SpecError(field, f"expected an object, got {type(d).__name__}")
    for k in required:
        if k not in d:
            raise SpecError(f"{field}.{k}" if field else k, "missing required field")
    extra = sorted(set(d) - set(required) - set(optional))
    if extra:
        raise SpecError(f"{field}.{extra[0]}" if field else extra[0],
                        f"unknown field (allowed: {', '.join(list(required) + list(optional))})")


def _mesh_ref(x, field: str) -> str:
    s = _str(x, field)
    if os.path.isabs(s) or s.startswith(("/", "\\")):
        raise SpecError(field, f"must be a path relative to the spec file, got absolute {s!r}")
    if not s.endswith(".npz"):
        raise SpecError(field, f"must name a .npz mesh, got {s!r}")
    return s


def _image_ref(x, field: str) -> str:
    s = _str(x, field)
    if not s.startswith("skimage:"):
        raise SpecError(field, f"must be 'skimage:<name>', got {s!r}")
    name = s[len("skimage:"):]
    if name not in SKIMAGE_IMAGES:
        raise SpecError(field, f"unknown scikit-image picture {name!r}; "
                               f"one of {', '.join(SKIMAGE_IMAGES)}")
    return s


def _material(d, field: str) -> dict:
    _keys(d, field, ("base_color", "roughness", "metallic"), ("texture",))
    out = {
        "base_color": _vec(d["base_color"], 3, f"{field}.base_color", 0.0, 1.0),
        "roughness": _num(d["roughness"], f"{field}.roughness", 0.0, 1.0),
        "metallic": _num(d["metallic"], f"{field}.metallic", 0.0, 1.0),
        "texture": None,
    }
    t = d.get("texture")
    if t is not None:
        tf = f"{field}.texture"
        _keys(t, tf, ("kind", "scale", "color2"), ("image",))
        kind = _str(t["kind"], f"{tf}.kind", TEXTURE_KINDS)
        tex = {"kind": kind, "scale": _num(t["scale"], f"{tf}.scale", 0.0, lo_open=True),
               "color2": _vec(t["color2"], 3, f"{tf}.color2", 0.0, 1.0)}
        if kind == "image":
            if "image" not in t:
                raise SpecError(f"{tf}.image", "missing required field (kind is 'image')")
            tex["image"] = _image_ref(t["image"], f"{tf}.image")
        elif t.get("image") is not None:
            raise SpecError(f"{tf}.image", f"only allowed when kind is 'image' (kind is {kind!r})")
        out["texture"] = tex
    return out


def _hand(d, field: str) -> dict:
    _keys(d, field, ("model", "side", "global_orient", "hand_pose", "betas", "transl", "mesh",
                     "wTh", "joints_h", "material"))
    joints = _mat(d["joints_h"], N_JOINTS, 3, f"{field}.joints_h")
    return {
        "model": _str(d["model"], f"{field}.model", HAND_MODELS),
        "side": _str(d["side"], f"{field}.side", HAND_SIDES),
        "global_orient": _vec(d["global_orient"], 3, f"{field}.global_orient"),
        "hand_pose": _vec(d["hand_pose"], 45, f"{field}.hand_pose"),
        "betas": _vec(d["betas"], 10, f"{field}.betas"),
        "transl": _vec(d["transl"], 3, f"{field}.transl"),
        "mesh": _mesh_ref(d["mesh"], f"{field}.mesh"),
        "wTh": _rigid(d["wTh"], f"{field}.wTh"),
        "joints_h": joints,
        "material": _material(d["material"], f"{field}.material"),
    }


def _obj(d, field: str) -> dict:
    _keys(d, field, ("category", "id", "mesh", "wTo", "material"))
    return {
        "category": _str(d["category"], f"{field}.category"),
        "id": _str(d["id"], f"{field}.id"),
        "mesh": _mesh_ref(d["mesh"], f"{field}.mesh"),
        "wTo": _rigid(d["wTo"], f"{field}.wTo"),
        "material": _material(d["material"], f"{field}.material"),
    }


def _camera(d, field: str) -> dict:
    _keys(d, field, ("name", "width", "height", "K", "cTw"))
    K = _mat(d["K"], 3, 3, f"{field}.K")
    if K[0][1] != 0 or K[1][0] != 0 or K[2][0] != 0 or K[2][1] != 0 or K[2][2] != 1:
        raise SpecError(f"{field}.K", "must be [[fx, 0, cx], [0, fy, cy], [0, 0, 1]] (no skew)")
    if K[0][0] <= 0 or K[1][1] <= 0:
        raise SpecError(f"{field}.K", f"focal lengths must be > 0, got fx={K[0][0]}, fy={K[1][1]}")
    return {
        "name": _str(d["name"], f"{field}.name"),
        "width": _int(d["width"], f"{field}.width", 1),
        "height": _int(d["height"], f"{field}.height", 1),
        "K": K,
        "cTw": _rigid(d["cTw"], f"{field}.cTw"),
    }


def _list(x, field: str, min_len: int = 0) -> list:
    if not isinstance(x, list):
        raise SpecError(field, f"expected a list, got {type(x).__name__}")
    if len(x) < min_len:
        raise SpecError(field, f"needs at least {min_len} entr{'y' if min_len == 1 else 'ies'}")
    return x


def validate(d) -> dict:
    """Check a SceneSpec and return a normalised plain copy; raise :class:`SpecError` naming the
    first bad field. Accepts numpy arrays anywhere a list is expected."""
    d = _plain(d)
    if not isinstance(d, dict):
        raise SpecError("", f"a SceneSpec is a JSON object, got {type(d).__name__}")
    if "version" not in d:
        raise SpecError("version", "missing required field")
    v = d["version"]
    if v != VERSION or isinstance(v, bool):
        raise SpecError("version", f"unsupported SceneSpec version {v!r} (this reader knows {VERSION})")
    _keys(d, "", ("version", "id", "seed", "hand", "object", "distractors", "table", "lights",
                  "world", "cameras", "render"), ("meta",))
    out = {"version": VERSION, "id": _str(d["id"], "id"), "seed": _int(d["seed"], "seed", 0)}
    out["hand"] = _hand(d["hand"], "hand")
    out["object"] = _obj(d["object"], "object")
    out["distractors"] = [_obj(o, f"distractors[{i}]")
                          for i, o in enumerate(_list(d["distractors"], "distractors"))]
    t = d["table"]
    if t is None:
        out["table"] = None
    else:
        _keys(t, "table", ("wTt", "size", "material"))
        out["table"] = {"wTt": _rigid(t["wTt"], "table.wTt"),
                        "size": _vec(t["size"], 2, "table.size"),
                        "material": _material(t["material"], "table.material")}
        if min(out["table"]["size"]) <= 0:
            raise SpecError("table.size", f"sizes must be > 0, got {out['table']['size']}")
    lights = []
    for i, li in enumerate(_list(d["lights"], "lights")):
        f = f"lights[{i}]"
        _keys(li, f, ("type", "wTl", "energy", "color", "size"))
        lights.append({"type": _str(li["type"], f"{f}.type", LIGHT_TYPES),
                       "wTl": _rigid(li["wTl"], f"{f}.wTl"),
                       "energy": _num(li["energy"], f"{f}.energy", 0.0),
                       "color": _vec(li["color"], 3, f"{f}.color", 0.0, 1.0),
                       "size": _num(li["size"], f"{f}.size", 0.0)})
    out["lights"] = lights
    w = d["world"]
    _keys(w, "world", ("color", "strength"), ("image",))
    out["world"] = {"color": _vec(w["color"], 3, "world.color", 0.0, 1.0),
                    "strength": _num(w["strength"], "world.strength", 0.0),
                    "image": None if w.get("image") is None else _image_ref(w["image"], "world.image")}
    cams = [_camera(c, f"cameras[{i}]") for i, c in enumerate(_list(d["cameras"], "cameras", 1))]
    names = [c["name"] for c in cams]
    for i, n in enumerate(names):
        if n in names[:i]:
            raise SpecError(f"cameras[{i}].name", f"duplicate camera name {n!r}")
    out["cameras"] = cams
    r = d["render"]
    _keys(r, "render", ("samples", "denoise", "seed"))
    out["render"] = {"samples": _int(r["samples"], "render.samples", 1),
                     "denoise": _bool(r["denoise"], "render.denoise"),
                     "seed": _int(r["seed"], "render.seed", 0)}
    if "meta" in d:
        if not isinstance(d["meta"], dict):
            raise SpecError("meta", f"expected an object, got {type(d['meta']).__name__}")
        try:
            json.dumps(d["meta"], allow_nan=False)
        except (TypeError, ValueError) as e:
            raise SpecError("meta", f"not plain finite JSON: {e}") from None
        out["meta"] = d["meta"]
    return out


def mesh_paths(spec: dict) -> dict[str, str]:
    """Field path -> relative mesh path of every mesh the spec references."""
    out = {"hand.mesh": spec["hand"]["mesh"], "object.mesh": spec["object"]["mesh"]}
    for i, o in enumerate(spec["distractors"]):
        out[f"distractors[{i}].mesh"] = o["mesh"]
    return out


def check_files(spec: dict, spec_path: str) -> None:
    """Raise :class:`SpecError` if a referenced mesh is missing or malformed (shapes, NaN or
    infinite vertices or uv, face indices out of range). The error's ``field`` is the first bad
    mesh field; its message lists every problem of every bad mesh."""
    base = os.path.dirname(os.path.abspath(spec_path))
    bad = []
    for field, rel in mesh_paths(spec).items():
        p = os.path.join(base, rel)
        if not os.path.isfile(p):
            bad.append((field, f"mesh file {rel!r} not found next to the spec"))
            continue
        problems = mesh_problems(p)
        if problems:
            bad.append((field, f"mesh file {rel!r} is not a valid mesh .npz: {'; '.join(problems)}"))
    if bad:
        msg = bad[0][1] + "".join(f"; {f}: {m}" for f, m in bad[1:])
        raise SpecError(bad[0][0], msg, spec_path)


def load(path, check_meshes: bool = False) -> dict:
    """Read and validate a SceneSpec JSON file (errors name the file and the field)."""
    path = os.fspath(path)
    try:
        with open(path, encoding="utf-8") as f:
            text = f.read()
    except OSError as e:
        raise SpecError("", f"cannot read: {e.strerror or e}", path) from None
    except UnicodeDecodeError as e:
        raise SpecError("", f"not valid JSON: not UTF-8 text (byte {e.start})", path) from None

    def _const(name):  # NaN / Infinity literals are not JSON; report them as a field error below
        return float(name.replace("-Infinity", "-inf").replace("Infinity", "inf"))

    try:
        raw = json.loads(text, parse_constant=_const)
    except json.JSONDecodeError as e:
        raise SpecError("", f"not valid JSON: {e}", path) from None
    except RecursionError:
        raise SpecError("", "not valid JSON: nested too deeply", path) from None
    try:
        spec = validate(raw)
    except SpecError as e:
        raise SpecError(e.field, e.message, path) from None
    if check_meshes:
        check_files(spec, path)
    return spec


def dumps(spec: dict) -> str:
    """Canonical JSON text of a validated spec (deterministic: sorted keys, repr floats)."""
    return json.dumps(validate(spec), indent=1, sort_keys=True, allow_nan=False) + "\n"


def save(spec: dict, path) -> dict:
    """Validate and write ``spec`` atomically (temporary file in the same folder, then rename).
    Returns the normalised spec."""
    path = os.fspath(path)
    spec = validate(spec)
    text = json.dumps(spec, indent=1, sort_keys=True, allow_nan=False) + "\n"
    _atomic_write(path, text.encode("utf-8"))
    return spec


def _atomic_write(path: str, data: bytes) -> None:
    from hoi_core import atomic

    atomic.write_bytes(path, data)


# --------------------------------------------------------------------------------------------
# .npz meshes with the standard library (format: NumPy .npy v1.0 members in a zip)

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
    _atomic_write(os.fspath(path), buf.getvalue())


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


# --------------------------------------------------------------------------------------------
# small standard-library geometry used by the example spec (and handy inside Blender)

def _det3(r) -> float:
    return (r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]))


def _sub(a, b):
    return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _unit(a):
    n = math.sqrt(sum(c * c for c in a))
    if n < 1e-12:
        raise ValueError("zero-length vector")
    return [c / n for c in a]


def look_at_cTw(eye, target, up=(0.0, 0.0, 1.0)) -> list[list[float]]:
    """OpenCV world->camera transform of a camera at ``eye`` looking at ``target`` (z forward,
    y down, x right; ``up`` is the world direction that appears up in the image)."""
    z = _unit(_sub(target, eye))
    x = _cross(z, list(up))
    if math.sqrt(sum(c * c for c in x)) < 1e-9:  # looking along up: pick another reference
        x = _cross(z, [0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0])
    x = _unit(x)
    y = _cross(z, x)
    R = [x, y, z]  # rows: camera axes in world coordinates
    t = [-sum(R[i][k] * eye[k] for k in range(3)) for i in range(3)]
    return [R[0] + [t[0]], R[1] + [t[1]], R[2] + [t[2]], [0.0, 0.0, 0.0, 1.0]]


def intrinsics(width: int, height: int, hfov_deg: float) -> list[list[float]]:
    """K for a pinhole with square pixels, the principal point at the image centre."""
    fx = 0.5 * width / math.tan(math.radians(hfov_deg) / 2.0)
    return [[fx, 0.0, width / 2.0], [0.0, fx, height / 2.0], [0.0, 0.0, 1.0]]


def translation(t) -> list[list[float]]:
    return [[1.0, 0.0, 0.0, float(t[0])], [0.0, 1.0, 0.0, float(t[1])],
            [0.0, 0.0, 1.0, float(t[2])], [0.0, 0.0, 0.0, 1.0]]


def icosphere(radius: float = 1.0, subdivisions: int = 2, center=(0.0, 0.0, 0.0), scale=(1.0, 1.0, 1.0)):
    """A watertight icosphere (vertices, faces), optionally scaled per axis (an ellipsoid)."""
    p = (1.0 + math.sqrt(5.0)) / 2.0
    verts = [_unit(v) for v in ([-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p],
                                [0, -1, -p], [0, 1, -p], [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1])]
    faces = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
             [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
             [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    for _ in range(subdivisions):
        cache: dict = {}

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                verts.append(_unit([(verts[a][k] + verts[b][k]) / 2 for k in range(3)]))
                cache[key] = len(verts) - 1
            return cache[key]

        new = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        faces = new
    v = [[center[k] + radius * scale[k] * q[k] for k in range(3)] for q in verts]
    return v, faces


def box(size=(1.0, 1.0, 1.0), center=(0.0, 0.0, 0.0)):
    """A watertight axis-aligned box (8 vertices, 12 outward-facing triangles)."""
    hx, hy, hz = (s / 2.0 for s in size)
    v = [[center[0] + sx * hx, center[1] + sy * hy, center[2] + sz * hz]
         for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    f = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    return v, f


def default_material(color=(0.5, 0.5, 0.5), roughness: float = 0.5, texture=None) -> dict:
    return {"base_color": [float(c) for c in color], "roughness": float(roughness),
            "metallic": 0.0, "texture": texture}


def example_spec(dirpath, n_cameras: int = 4, width: int = 64, height: int = 64,
                 with_table: bool = True, n_distractors: int = 1) -> dict:
    """Write a small valid SceneSpec (``scene.json``) and its meshes into ``dirpath``; return it.

    Plain geometry for unit tests of the spec and the renderer: the "hand" is an ellipsoid in
    the hand frame (palm side -z, extending along +x), the object a sphere with UVs touching
    the palm, a box distractor, a table at z = 0, cameras on a ring looking at the wrist region.
    Real plans use the hand model (hoi_core.scene.plan)."""
    os.makedirs(dirpath, exist_ok=True)
    hv, hf = icosphere(1.0, 2, center=(0.08, 0.0, 0.0), scale=(0.09, 0.045, 0.02))
    write_mesh_npz(os.path.join(dirpath, "hand.npz"), hv, hf)
    ov, of = icosphere(0.035, 2)
    uv = [[0.5 + math.atan2(p[1], p[0]) / (2 * math.pi), 0.5 + math.asin(max(-1.0, min(1.0, p[2] / 0.035))) / math.pi]
          for p in ov]
    write_mesh_npz(os.path.join(dirpath, "object.npz"), ov, of, uv=uv)
    # hand frame: wrist at (0, 0, 0.12), palm facing down (-z of h = -z of w): wTh = translation
    wTh = translation((-0.06, 0.0, 0.12))
    # object centre under the palm: palm surface at hand z = -0.02 -> world z = 0.10
    wTo = translation((0.02, 0.0, 0.12 - 0.02 - 0.035))
    joints_h = [[0.0, 0.0, 0.0]] + [[0.03 + 0.035 * (j % 4), 0.04 - 0.02 * (j // 4), 0.0]
                                    for j in range(20)]
    distractors = []
    for i in range(n_distractors):
        name = f"distractor_{i:02d}.npz"
        bv, bf = box((0.05, 0.05, 0.08))
        write_mesh_npz(os.path.join(dirpath, name), bv, bf)
        distractors.append({"category": "box", "id": f"box-{i}", "mesh": name,
                            "wTo": translation((0.18, -0.15 + 0.1 * i, 0.04)),
                            "material": default_material((0.2, 0.3, 0.7))})
    target = [0.0, 0.0, 0.1]
    cams = []
    for i in range(n_cameras):
        a = 2 * math.pi * i / n_cameras
        eye = [0.6 * math.cos(a), 0.6 * math.sin(a), 0.45]
        cams.append({"name": f"cam{i:02d}", "width": width, "height": height,
                     "K": intrinsics(width, height, 50.0), "cTw": look_at_cTw(eye, target)})
    spec = {
        "version": VERSION, "id": "example", "seed": 0,
        "hand": {"model": "builtin", "side": "right", "global_orient": [0.0] * 3,
                 "hand_pose": [0.0] * 45, "betas": [0.0] * 10, "transl": [0.0] * 3,
                 "mesh": "hand.npz", "wTh": wTh, "joints_h": joints_h,
                 "material": default_material((0.8, 0.6, 0.5), 0.6)},
        "object": {"category": "ball", "id": "ball-0", "mesh": "object.npz", "wTo": wTo,
                   "material": default_material((0.8, 0.2, 0.1), 0.4,
                                                {"kind": "checker", "scale": 8.0,
                                                 "color2": [0.9, 0.9, 0.9]})},
        "distractors": distractors,
        "table": ({"wTt": translation((0.0, 0.0, 0.0)), "size": [1.0, 1.0],
                   "material": default_material((0.6, 0.5, 0.4), 0.8,
                                                {"kind": "image", "image": "skimage:brick",
                                                 "scale": 2.0, "color2": [0.0, 0.0, 0.0]})}
                  if with_table else None),
        "lights": [{"type": "AREA", "wTl": translation((0.0, 0.0, 1.5)), "energy": 60.0,
                    "color": [1.0, 1.0, 1.0], "size": 0.5},
                   {"type": "POINT", "wTl": translation((0.6, -0.6, 0.8)), "energy": 20.0,
                    "color": [1.0, 0.95, 0.9], "size": 0.05}],
        "world": {"color": [0.3, 0.3, 0.32], "strength": 0.5, "image": None},
        "cameras": cams,
        "render": {"samples": 8, "denoise": False, "seed": 0},
    }
    return save(spec, os.path.join(dirpath, "scene.json"))
