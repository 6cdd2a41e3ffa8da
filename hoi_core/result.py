"""The Result format: what a model (or a dataset frame's ground truth) hands to the Blender add-on.

Standard library + numpy only, and only relative imports inside ``hoi_core``: the Blender
extension vendors this module and imports it without the rest of the toolkit.

A result is a folder (full reference: docs/result-format.md)::

    RESULT_DIR/
      result.json                 {"format": "hoi-result", "version": 2, ...}
      meshes/hand_h.npz           hand mesh in the hand frame h        (optional part)
      meshes/hand_w.npz           the same mesh in the world frame     (= wTh @ hand_h)
      meshes/object_h.npz         object mesh in the hand frame        (optional part)
      meshes/object_w.npz         the same mesh in the world frame
      textures/hand.png           the hand's colour texture (optional; needs ``uv`` in its meshes)
      textures/object.png         the object's colour texture (optional)
      views/00.png ...            the input image of each view (optional)
      per_view/00/hand_h.npz ...  per-view reconstructions, hand frame (optional)

Mesh files are ``.npz`` with ``vertices`` (N,3) float32 metres, ``faces`` (F,3) int32, an
optional ``colors`` (N,3) or (N,4) uint8 (sRGB vertex colours), and (version 2) optional ``uv``
(N,2) float32 in [0, 1] (texture coordinates, origin at the image's bottom-left as in OpenGL/Blender;
vertices are split at UV seams) with ``vmap`` (N,) int32, each vertex's index in the unsplit mesh
(so a reader can weld the seams again, e.g. to rig the hand).

``result.json``::

    format "hoi-result", version 2 (1 still read), id str
    source   {kind "ground-truth"|"reconstruction"|"synthesis"|str, ...free-form strings/numbers}
    wTh      4x4 rigid (hand frame -> world)
    hand     null | {side "right"|"left", mesh_h, mesh_w (paths relative to the folder),
                     params null | {model "builtin"|"mano", global_orient[3], hand_pose[45],
                                    betas[10], transl[3]},
                     joints_w null | [21][3] (world, manopth keypoint order),
                     material null | {base_color[3], roughness, metallic},
                     texture null | relative path of a PNG (version 2)}
    object   null | {category str|null, id str|null, mesh_h, mesh_w, wTo null | 4x4, material, texture}
    views    [{name, width, height, K 3x3, cTw 4x4 (OpenCV), image null | relative path}]
    per_view [{view (a name in views), hand null | path, object null | path}]  (hand frame)
    timings  {name: seconds}, versions {name: str}

API: :class:`Result` (meshes held in the hand frame; :meth:`Result.mesh_w` gives world ones),
:func:`write_result` (validates, writes to a temporary folder beside the target, then renames it
into place), :func:`read_result` (validates everything, including that every ``*_w`` mesh equals
``wTh`` applied to its ``*_h`` mesh), :func:`read_ply` (a PLY as a :class:`Mesh`, through
:mod:`hoi_core.data.ply`, the project's one reader) and :func:`from_frame` (a dataset frame's ground
truth as a Result; it lives in :mod:`hoi_core.data.ground_truth`, with the dataset access layer).
"""
from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from . import __version__, atomic
from .data import format as _fmt
from .data import ply as _ply
from .errors import InputError
from .geometry import transforms as _tf

FORMAT = "hoi-result"
VERSION = 2
#: versions this reader accepts (version 1 has no ``uv``/``vmap`` arrays and no ``texture`` entries)
READ_VERSIONS = (1, 2)
#: tolerance (metres) between a stored world mesh and wTh applied to its hand-frame mesh
WORLD_TOL = 1e-4
N_KEYPOINTS = 21
SIDES = ("right", "left")
HAND_MODELS = ("builtin", "mano")
PARAM_SIZES = {"global_orient": 3, "hand_pose": 45, "betas": 10, "transl": 3}
IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg", ".exr", ".tif", ".tiff", ".webp", ".bmp")


class ResultError(InputError):
    """A result folder or a Result object is malformed; the message names the file and field."""


# ----------------------------------------------------------------------------------------------
# data classes


@dataclass
class Mesh:
    """A triangle mesh: vertices (N,3) float32 metres, faces (F,3) int32, colors (N,3|4) uint8;
    ``uv`` (N,2) float32 texture coordinates in [0, 1] and ``vmap`` (N,) int32 (index of each
    vertex in the mesh before it was split at UV seams), both optional."""

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray | None = None
    uv: np.ndarray | None = None
    vmap: np.ndarray | None = None

    def __post_init__(self):
        self.vertices = np.asarray(self.vertices, dtype=np.float32)
        self.faces = np.asarray(self.faces, dtype=np.int32)
        if self.colors is not None:
            c = np.asarray(self.colors)
            if c.dtype.kind == "f":
                c = np.clip(np.rint(c * 255.0), 0, 255)
            self.colors = c.astype(np.uint8)
        if self.uv is not None:
            self.uv = np.asarray(self.uv, dtype=np.float32)
        if self.vmap is not None:
            self.vmap = np.asarray(self.vmap, dtype=np.int32)

    def transformed(self, T) -> "Mesh":
        """This mesh with ``T`` (4x4) applied to its vertices (faces, colours and UVs shared)."""
        T = np.asarray(T, dtype=np.float64)
        v = self.vertices.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        return Mesh(v.astype(np.float32), self.faces, self.colors, self.uv, self.vmap)

    def welded(self) -> "Mesh":
        """The mesh before its split at UV seams (``vmap``): one vertex per original index, no UVs.
        A mesh without ``vmap`` is returned as it is."""
        if self.vmap is None:
            return self
        n = int(self.vmap.max()) + 1 if len(self.vmap) else 0
        v = np.zeros((n, 3), np.float32)
        v[self.vmap] = self.vertices
        c = None
        if self.colors is not None:
            c = np.zeros((n, self.colors.shape[1]), np.uint8)
            c[self.vmap] = self.colors
        return Mesh(v, self.vmap[self.faces], c)


@dataclass
class View:
    """One camera: OpenCV intrinsics ``K`` (pixels) and extrinsics ``cTw``; optional image file."""

    name: str
    width: int
    height: int
    K: np.ndarray
    cTw: np.ndarray
    image: Path | None = None

    def __post_init__(self):
        self.K = np.asarray(self.K, dtype=np.float64)
        self.cTw = np.asarray(self.cTw, dtype=np.float64)
        self.image = Path(self.image) if self.image is not None else None

    def project(self, points_w) -> np.ndarray:
        """(N,3) world points -> (N,2) pixel coordinates (continuous; pixel centres at +0.5)."""
        p = np.asarray(points_w, dtype=np.float64)
        pc = p @ self.cTw[:3, :3].T + self.cTw[:3, 3]
        uvw = pc @ self.K.T
        return uvw[:, :2] / uvw[:, 2:3]


@dataclass
class PerView:
    """A reconstruction from a single view (hand-frame meshes)."""

    view: str
    hand: Mesh | None = None
    object: Mesh | None = None


@dataclass
class Result:
    """A hand-object result. Meshes are in the hand frame ``h``; ``wTh`` places them in the world."""

    wTh: np.ndarray
    hand: Mesh | None = None
    object: Mesh | None = None
    id: str = "result"
    side: str = "right"
    hand_params: dict | None = None
    joints_w: np.ndarray | None = None
    hand_material: dict | None = None
    object_material: dict | None = None
    #: colour textures (version 2): a PNG path, or an (H,W,3|4) uint8 sRGB array (row 0 = top,
    #: i.e. uv v = 1), written as ``textures/<part>.png``; the part's mesh needs ``uv``
    hand_texture: "Path | np.ndarray | None" = None
    object_texture: "Path | np.ndarray | None" = None
    object_category: str | None = None
    object_id: str | None = None
    wTo: np.ndarray | None = None
    views: list[View] = field(default_factory=list)
    per_view: list[PerView] = field(default_factory=list)
    source: dict = field(default_factory=lambda: {"kind": "reconstruction"})
    timings: dict = field(default_factory=dict)
    versions: dict = field(default_factory=dict)
    path: Path | None = None  # the folder it was read from (set by read_result)

    def __post_init__(self):
        self.wTh = np.asarray(self.wTh, dtype=np.float64)
        if self.joints_w is not None:
            self.joints_w = np.asarray(self.joints_w, dtype=np.float64)
        if self.wTo is not None:
            self.wTo = np.asarray(self.wTo, dtype=np.float64)
        for part in ("hand", "object"):
            t = getattr(self, f"{part}_texture")
            if t is not None and not isinstance(t, np.ndarray):
                setattr(self, f"{part}_texture", Path(t))

    def mesh_w(self, part: str) -> Mesh | None:
        """The ``"hand"`` or ``"object"`` mesh in the world frame (None when the part is absent)."""
        m = getattr(self, part)
        return None if m is None else m.transformed(self.wTh)

    def view(self, name: str) -> View:
        for v in self.views:
            if v.name == name:
                return v
        raise KeyError(name)


# ----------------------------------------------------------------------------------------------
# validation helpers (messages name the field: "views[2].K")


def _err(where: str, msg: str) -> ResultError:
    return ResultError(f"{where}: {msg}")


def _finite_array(x, shape, where: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise _err(where, f"expected numbers of shape {shape}") from None
    if a.shape != tuple(shape):
        raise _err(where, f"expected shape {tuple(shape)}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise _err(where, "contains NaN or infinity")
    return a


def _rigid(x, where: str) -> np.ndarray:
    T = _finite_array(x, (4, 4), where)
    if np.max(np.abs(T[3] - (0.0, 0.0, 0.0, 1.0))) > _tf.RIGID_TOL:
        raise _err(where, "last row must be [0, 0, 0, 1]")
    if not _tf.is_rigid(T):
        raise _err(where, "rotation part is not a proper rotation (orthonormal, det +1)")
    return T


def _intrinsics(x, where: str) -> np.ndarray:
    K = _finite_array(x, (3, 3), where)
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise _err(where, "focal lengths fx, fy must be positive")
    if not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0 or K[0, 1] != 0:
        raise _err(where, "expected [[fx,0,cx],[0,fy,cy],[0,0,1]] (no skew)")
    return K


def _check_mesh(m, where: str) -> Mesh:
    if not isinstance(m, Mesh):
        raise _err(where, f"expected a Mesh, got {type(m).__name__}")
    v, f = m.vertices, m.faces
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
        raise _err(where, f"vertices must be (N,3) with N > 0, got {v.shape}")
    if not np.all(np.isfinite(v)):
        raise _err(where, "vertices contain NaN or infinity")
    if f.ndim != 2 or f.shape[1] != 3:
        raise _err(where, f"faces must be (F,3), got {f.shape}")
    if len(f) and (f.min() < 0 or f.max() >= len(v)):
        raise _err(where, f"face indices out of range [0, {len(v)})")
    if m.colors is not None:
        c = m.colors
        if c.ndim != 2 or c.shape[0] != len(v) or c.shape[1] not in (3, 4):
            raise _err(where, f"colors must be (N,3) or (N,4) with N = {len(v)}, got {c.shape}")
    if m.uv is not None:
        uv = m.uv
        if uv.shape != (len(v), 2):
            raise _err(where, f"uv must be (N,2) with N = {len(v)}, got {uv.shape}")
        if not np.all(np.isfinite(uv)) or uv.min() < -1e-6 or uv.max() > 1 + 1e-6:
            raise _err(where, "uv must be finite and within [0, 1]")
    if m.vmap is not None:
        if m.vmap.shape != (len(v),):
            raise _err(where, f"vmap must be (N,) with N = {len(v)}, got {m.vmap.shape}")
        if m.vmap.min() < 0:
            raise _err(where, "vmap holds negative indices")
        welded = np.full(int(m.vmap.max()) + 1, -1, np.int64)
        welded[m.vmap] = np.arange(len(v))
        if np.abs(v - v[welded[m.vmap]]).max() > 1e-6:
            raise _err(where, "vertices sharing a vmap index have different positions")
    return m


def _check_texture(t, mesh, where: str):
    if t is None:
        return None
    if mesh is None or mesh.uv is None:
        raise _err(where, "a texture needs the part's mesh with uv coordinates")
    if isinstance(t, np.ndarray):
        if t.dtype != np.uint8 or t.ndim != 3 or t.shape[2] not in (3, 4) or min(t.shape[:2]) < 1:
            raise _err(where, f"expected an (H,W,3|4) uint8 image, got {t.dtype} {t.shape}")
        return t
    t = Path(t)
    if t.suffix.lower() != ".png":
        raise _err(where, f"textures are PNG files, got {t.name!r}")
    return t


def _check_params(p, where: str) -> dict:
    if not isinstance(p, dict):
        raise _err(where, "expected an object")
    model = p.get("model", "builtin")
    if model not in HAND_MODELS:
        raise _err(f"{where}.model", f"expected one of {HAND_MODELS}, got {model!r}")
    out = {"model": model}
    for k, n in PARAM_SIZES.items():
        if k not in p:
            raise _err(f"{where}.{k}", "missing")
        out[k] = _finite_array(p[k], (n,), f"{where}.{k}").tolist()
    return out


def _check_material(m, where: str) -> dict | None:
    if m is None:
        return None
    if not isinstance(m, dict):
        raise _err(where, "expected an object or null")
    out = {}
    if "base_color" in m:
        c = _finite_array(m["base_color"], (3,), f"{where}.base_color")
        out["base_color"] = [float(x) for x in np.clip(c, 0.0, 1.0)]
    for k in ("roughness", "metallic"):
        if k in m:
            out[k] = float(_finite_array(m[k], (), f"{where}.{k}"))
    return out


def _check_plain(d, where: str) -> dict:
    if d is None:
        return {}
    if not isinstance(d, dict):
        raise _err(where, "expected an object")
    try:
        json.dumps(d, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise _err(where, f"not plain JSON ({e})") from None
    return dict(d)


def validate(result: Result) -> Result:
    """Check a :class:`Result` in memory; raises :class:`ResultError` naming the field."""
    if not isinstance(result, Result):
        raise ResultError(f"expected a Result, got {type(result).__name__}")
    if not isinstance(result.id, str) or not result.id:
        raise _err("id", "must be a non-empty string")
    _rigid(result.wTh, "wTh")
    if result.hand is None and result.object is None:
        raise _err("hand/object", "a result needs at least one of the hand and the object")
    if result.hand is not None:
        _check_mesh(result.hand, "hand.mesh")
    if result.object is not None:
        _check_mesh(result.object, "object.mesh")
    if result.side not in SIDES:
        raise _err("hand.side", f"expected one of {SIDES}, got {result.side!r}")
    if result.hand_params is not None:
        result.hand_params = _check_params(result.hand_params, "hand.params")
    if result.joints_w is not None:
        _finite_array(result.joints_w, (N_KEYPOINTS, 3), "hand.joints_w")
    if result.wTo is not None:
        _rigid(result.wTo, "object.wTo")
    result.hand_material = _check_material(result.hand_material, "hand.material")
    result.object_material = _check_material(result.object_material, "object.material")
    result.hand_texture = _check_texture(result.hand_texture, result.hand, "hand.texture")
    result.object_texture = _check_texture(result.object_texture, result.object, "object.texture")
    names = set()
    for i, v in enumerate(result.views):
        w = f"views[{i}]"
        if not isinstance(v, View):
            raise _err(w, f"expected a View, got {type(v).__name__}")
        if not isinstance(v.name, str) or not v.name or "/" in v.name or "\\" in v.name:
            raise _err(f"{w}.name", "must be a non-empty string without slashes")
        if v.name in names:
            raise _err(f"{w}.name", f"duplicate view name {v.name!r}")
        names.add(v.name)
        for k in ("width", "height"):
            val = getattr(v, k)
            if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val <= 0:
                raise _err(f"{w}.{k}", f"must be a positive integer, got {val!r}")
        _intrinsics(v.K, f"{w}.K")
        _rigid(v.cTw, f"{w}.cTw")
        if v.image is not None:
            if v.image.suffix.lower() not in IMAGE_SUFFIXES:
                raise _err(f"{w}.image", f"unsupported image type {v.image.suffix!r}")
    for i, pv in enumerate(result.per_view):
        w = f"per_view[{i}]"
        if pv.view not in names:
            raise _err(f"{w}.view", f"{pv.view!r} is not one of the views {sorted(names)}")
        if pv.hand is None and pv.object is None:
            raise _err(w, "needs a hand or an object mesh")
        if pv.hand is not None:
            _check_mesh(pv.hand, f"{w}.hand")
        if pv.object is not None:
            _check_mesh(pv.object, f"{w}.object")
    result.source = _check_plain(result.source, "source")
    result.timings = _check_plain(result.timings, "timings")
    result.versions = _check_plain(result.versions, "versions")
    return result


# ----------------------------------------------------------------------------------------------
# mesh files


def _save_npz(path: Path, m: Mesh) -> None:
    arrays = {"vertices": m.vertices.astype(np.float32), "faces": m.faces.astype(np.int32)}
    if m.colors is not None:
        arrays["colors"] = m.colors.astype(np.uint8)
    if m.uv is not None:
        arrays["uv"] = m.uv.astype(np.float32)
    if m.vmap is not None:
        arrays["vmap"] = m.vmap.astype(np.int32)
    with open(path, "wb") as fh:
        np.savez_compressed(fh, **arrays)


def write_png(path, image: np.ndarray) -> None:
    """An (H,W,3|4) uint8 array as an 8-bit RGB(A) PNG (standard library only: the extension
    vendors this module and Blender's Python has no Pillow)."""
    import struct
    import zlib

    a = np.ascontiguousarray(image, dtype=np.uint8)
    h, w, c = a.shape
    raw = np.concatenate([np.zeros((h, 1), np.uint8), a.reshape(h, w * c)], axis=1).tobytes()

    def chunk(tag: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)

    png = (b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", struct.pack(">IIBBBBB", w, h, 8, 6 if c == 4 else 2, 0, 0, 0))
           + chunk(b"IDAT", zlib.compress(raw, 6)) + chunk(b"IEND", b""))
    with open(path, "wb") as fh:
        fh.write(png)


def load_mesh_npz(path, where: str | None = None) -> Mesh:
    """Read a mesh ``.npz`` (vertices, faces, optional colors); errors name the file."""
    path = Path(path)
    where = where or str(path)
    if not path.is_file():
        raise _err(where, f"mesh file {path} does not exist")
    try:
        with np.load(path, allow_pickle=False) as z:
            if "vertices" not in z or "faces" not in z:
                raise _err(where, f"{path.name} needs arrays 'vertices' and 'faces' (has {sorted(z.files)})")
            m = Mesh(z["vertices"], z["faces"], z["colors"] if "colors" in z else None,
                     z["uv"] if "uv" in z else None, z["vmap"] if "vmap" in z else None)
    except ResultError:
        raise
    except Exception as e:  # zipfile.BadZipFile, ValueError (pickled arrays), OSError
        raise _err(where, f"cannot read mesh file {path}: {e}") from None
    return _check_mesh(m, where)


# ----------------------------------------------------------------------------------------------
# write


def _plain_matrix(a) -> list:
    return [[float(x) for x in row] for row in np.asarray(a, dtype=np.float64)]


def atomic_dir(out_dir: Path, overwrite: bool):
    """A temporary folder beside ``out_dir`` and a function that moves it into place (the one
    helper for folder outputs: results, dataset exports)."""
    out_dir = Path(out_dir)
    parent = out_dir.parent
    parent.mkdir(parents=True, exist_ok=True)
    if out_dir.exists():
        if not out_dir.is_dir():
            raise InputError(f"--out {out_dir}: exists and is not a folder")
        if any(out_dir.iterdir()) and not overwrite:
            raise InputError(f"--out {out_dir}: folder exists and is not empty (pass overwrite)")
    tmp = Path(atomic.temp_dir(parent, prefix=f".{out_dir.name}.tmp-"))

    def commit():
        atomic.swap_dir(tmp, out_dir)  # an existing (empty or overwritten) folder is replaced

    return tmp, commit


def write_result(result: Result, out_dir, overwrite: bool = False) -> Path:
    """Validate ``result`` and write it as a result folder at ``out_dir`` (atomically).

    ``out_dir`` may be missing or an empty folder; a non-empty one is replaced only when
    ``overwrite`` is true. View images are copied into ``views/<name><suffix>``.
    Returns the folder's path.
    """
    validate(result)
    for i, v in enumerate(result.views):
        if v.image is not None and not v.image.is_file():
            raise _err(f"views[{i}].image", f"image file {v.image} does not exist")
    for part in ("hand", "object"):
        t = getattr(result, f"{part}_texture")
        if isinstance(t, Path) and not t.is_file():
            raise _err(f"{part}.texture", f"texture file {t} does not exist")
    out_dir = Path(out_dir)
    tmp, commit = atomic_dir(out_dir, overwrite)
    try:
        (tmp / "meshes").mkdir()
        doc = {
            "format": FORMAT,
            "version": VERSION,
            "id": result.id,
            "source": result.source,
            "wTh": _plain_matrix(result.wTh),
            "hand": None,
            "object": None,
            "views": [],
            "per_view": [],
            "timings": result.timings,
            "versions": {"hoi_toolkit": __version__, **result.versions},
        }
        for part in ("hand", "object"):
            m = getattr(result, part)
            if m is None:
                continue
            _save_npz(tmp / "meshes" / f"{part}_h.npz", m)
            _save_npz(tmp / "meshes" / f"{part}_w.npz", result.mesh_w(part))
            entry = {"mesh_h": f"meshes/{part}_h.npz", "mesh_w": f"meshes/{part}_w.npz", "texture": None}
            tex = getattr(result, f"{part}_texture")
            if tex is not None:
                (tmp / "textures").mkdir(exist_ok=True)
                entry["texture"] = f"textures/{part}.png"
                if isinstance(tex, np.ndarray):
                    write_png(tmp / entry["texture"], tex)
                else:
                    shutil.copyfile(tex, tmp / entry["texture"])
            if part == "hand":
                entry.update(
                    side=result.side,
                    params=result.hand_params,
                    joints_w=None if result.joints_w is None else _plain_matrix(result.joints_w),
                    material=result.hand_material,
                )
            else:
                entry.update(
                    category=result.object_category,
                    id=result.object_id,
                    wTo=None if result.wTo is None else _plain_matrix(result.wTo),
                    material=result.object_material,
                )
            doc[part] = entry
        if result.views:
            (tmp / "views").mkdir()
        for v in result.views:
            image = None
            if v.image is not None:
                image = f"views/{v.name}{v.image.suffix.lower()}"
                shutil.copyfile(v.image, tmp / image)
            doc["views"].append({
                "name": v.name, "width": int(v.width), "height": int(v.height),
                "K": _plain_matrix(v.K), "cTw": _plain_matrix(v.cTw), "image": image,
            })
        for pv in result.per_view:
            entry = {"view": pv.view, "hand": None, "object": None}
            d = tmp / "per_view" / pv.view
            d.mkdir(parents=True, exist_ok=True)
            for part in ("hand", "object"):
                m = getattr(pv, part)
                if m is not None:
                    _save_npz(d / f"{part}_h.npz", m)
                    entry[part] = f"per_view/{pv.view}/{part}_h.npz"
            doc["per_view"].append(entry)
        with open(tmp / "result.json", "w", encoding="utf-8") as fh:
            json.dump(doc, fh, indent=1, allow_nan=False)
            fh.write("\n")
        commit()
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out_dir


# ----------------------------------------------------------------------------------------------
# read


def _resolve(folder: Path, rel, where: str) -> Path:
    if not isinstance(rel, str) or not rel:
        raise _err(where, "expected a relative path string")
    p = Path(rel)
    if p.is_absolute() or ".." in p.parts:
        raise _err(where, f"path {rel!r} must stay inside the result folder")
    full = folder / p
    real, root = os.path.realpath(full), os.path.realpath(folder)
    if os.path.commonpath([real, root]) != root:   # a symbolic link leading out of the folder
        raise _err(where, f"path {rel!r} leads outside the result folder (a link to {real})")
    return full


def _existing_file(folder: Path, rel, where: str, what: str) -> Path | None:
    """``rel`` (None, or a path inside ``folder``) resolved, and required to be a file."""
    if rel is None:
        return None
    p = _resolve(folder, rel, where)
    if not p.is_file():
        raise _err(where, f"{what} file {p} does not exist")
    return p


def _get(d: dict, key: str, where: str):
    if key not in d:
        raise _err(f"{where}.{key}" if where else key, "missing")
    return d[key]


def read_result(path) -> Result:
    """Read and validate a result folder (or its ``result.json``); raises :class:`ResultError`."""
    path = Path(path)
    jpath = path if path.suffix.lower() == ".json" else path / "result.json"
    folder = jpath.parent
    if not jpath.is_file():
        raise ResultError(f"{jpath}: no result.json here (is {path} a result folder?)")
    doc = _fmt.read_json(jpath, "result.json", error=ResultError)
    try:
        return _from_doc(doc, folder)
    except ResultError as e:
        raise ResultError(f"{jpath}: {e}") from None


def _from_doc(doc, folder: Path) -> Result:
    if not isinstance(doc, dict):
        raise ResultError("top level must be a JSON object")
    if doc.get("format") != FORMAT:
        raise _err("format", f"expected {FORMAT!r}, got {doc.get('format')!r}")
    version = doc.get("version")
    if version not in READ_VERSIONS or isinstance(version, bool):
        raise _err("version", f"unsupported version {version!r} (this reader knows {list(READ_VERSIONS)})")
    wTh = _rigid(_get(doc, "wTh", ""), "wTh")
    kw: dict = {"wTh": wTh, "id": _get(doc, "id", ""), "path": folder}
    for part in ("hand", "object"):
        d = doc.get(part)
        if d is None:
            continue
        if not isinstance(d, dict):
            raise _err(part, "expected an object or null")
        mh = load_mesh_npz(_resolve(folder, _get(d, "mesh_h", part), f"{part}.mesh_h"), f"{part}.mesh_h")
        mw = load_mesh_npz(_resolve(folder, _get(d, "mesh_w", part), f"{part}.mesh_w"), f"{part}.mesh_w")
        if mw.vertices.shape != mh.vertices.shape or not np.array_equal(mw.faces, mh.faces):
            raise _err(f"{part}.mesh_w", "does not have the same vertices/faces as mesh_h")
        dev = float(np.abs(mh.transformed(wTh).vertices - mw.vertices).max())
        if dev > WORLD_TOL:
            raise _err(f"{part}.mesh_w", f"differs from wTh @ mesh_h by {dev * 1000:.3f} mm")
        for k in ("uv", "vmap"):
            a, b = getattr(mh, k), getattr(mw, k)
            if (a is None) != (b is None) or (a is not None and not np.array_equal(a, b)):
                raise _err(f"{part}.mesh_w", f"its {k} differs from mesh_h's")
        if version == 1 and (mh.uv is not None or mh.vmap is not None or d.get("texture") is not None):
            raise _err(part, "uv, vmap and texture need version 2")
        kw[f"{part}_texture"] = _existing_file(folder, d.get("texture"), f"{part}.texture", "texture")
        kw[part] = mh
        if part == "hand":
            kw["side"] = d.get("side", "right")
            kw["hand_params"] = d.get("params")
            kw["joints_w"] = d.get("joints_w")
            kw["hand_material"] = d.get("material")
        else:
            kw["object_category"] = d.get("category")
            kw["object_id"] = d.get("id")
            kw["wTo"] = d.get("wTo")
            kw["object_material"] = d.get("material")
    if kw.get("joints_w") is not None:
        kw["joints_w"] = _finite_array(kw["joints_w"], (N_KEYPOINTS, 3), "hand.joints_w")
    if kw.get("wTo") is not None:
        kw["wTo"] = _rigid(kw["wTo"], "object.wTo")
    views = doc.get("views", [])
    if not isinstance(views, list):
        raise _err("views", "expected a list")
    kw["views"] = []
    for i, v in enumerate(views):
        w = f"views[{i}]"
        if not isinstance(v, dict):
            raise _err(w, "expected an object")
        image = _existing_file(folder, v.get("image"), f"{w}.image", "image")
        kw["views"].append(View(
            name=_get(v, "name", w), width=_get(v, "width", w), height=_get(v, "height", w),
            K=_finite_array(_get(v, "K", w), (3, 3), f"{w}.K"),
            cTw=_finite_array(_get(v, "cTw", w), (4, 4), f"{w}.cTw"), image=image,
        ))
    per_view = doc.get("per_view", [])
    if not isinstance(per_view, list):
        raise _err("per_view", "expected a list")
    kw["per_view"] = []
    for i, pv in enumerate(per_view):
        w = f"per_view[{i}]"
        if not isinstance(pv, dict):
            raise _err(w, "expected an object")
        meshes = {}
        for part in ("hand", "object"):
            rel = pv.get(part)
            meshes[part] = None if rel is None else load_mesh_npz(_resolve(folder, rel, f"{w}.{part}"), f"{w}.{part}")
        kw["per_view"].append(PerView(view=_get(pv, "view", w), **meshes))
    for k in ("source", "timings", "versions"):
        kw[k] = doc.get(k) or {}
    return validate(Result(**kw))


# ----------------------------------------------------------------------------------------------
# PLY (the dataset's meshes/*.ply) as a Mesh; a frame's ground truth: hoi_core.data.ground_truth

def read_ply(path) -> Mesh:
    """A triangle mesh from a PLY file (the project's one reader, :func:`hoi_core.data.ply.read_ply`:
    ASCII or binary, vertex x/y/z, optional red/green/blue[/alpha] colours, faces as a
    ``vertex_indices``/``vertex_index`` list). Raises :class:`ResultError` naming the file."""
    try:
        m = _ply.read_ply(path)
    except _ply.PlyError as e:
        raise ResultError(str(e)) from None
    return _check_mesh(Mesh(m.vertices, m.faces, m.colors), str(path))


def from_frame(frame_dir) -> Result:
    """The ground truth of a rendered dataset frame (``DIR/frames/000000``) as a :class:`Result`:
    moved to :func:`hoi_core.data.ground_truth.from_frame` (the dataset access layer; this module is
    the Result format only). Raises :class:`InputError` naming the file."""
    from .data.ground_truth import from_frame as _from_frame
    return _from_frame(frame_dir)
