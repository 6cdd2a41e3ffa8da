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
The mesh codec lives in :mod:`hoi_core.scene.npz`, the small geometry and :func:`example_spec` in
:mod:`hoi_core.scene.primitives` (both standard library only, re-exported here).
Full reference: docs/scene-spec.md.
"""
from __future__ import annotations

import json
import math
import os

from hoi_core.errors import InputError
# the mesh .npz codec and the stdlib geometry live in their own modules (re-exported here)
from hoi_core.scene.npz import (_DTYPES, _bad_rows, _flat, _npy_bytes, _parse_npy,  # noqa: F401
                                _read_npz_arrays, _shape2, _value_problems, _values, mesh_problems,
                                read_mesh_npz, write_mesh_npz)
from hoi_core.scene.primitives import (_cross, _det3, _sub, _unit, box, default_material,  # noqa: F401
                                       example_spec, icosphere, intrinsics, look_at_cTw, translation)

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
    atomic_write(path, text.encode("utf-8"))
    return spec


def atomic_write(path: str, data: bytes) -> None:
    """Write ``data`` to ``path`` atomically (:func:`hoi_core.atomic.write_bytes`: a temporary
    file in the same folder, then a rename; the temporary file is removed on failure)."""
    from hoi_core import atomic

    atomic.write_bytes(path, data)


_atomic_write = atomic_write  # the former private name (kept for outside code; the planner uses hoi_core.atomic)
