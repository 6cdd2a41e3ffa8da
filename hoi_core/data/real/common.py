"""What the real-dataset loaders share: the frame/view interface, conventions, safe file readers,
the hand frame from joints, and the optional MANO hand.

The interface (``RealFrame`` / ``RealView``) mirrors :mod:`hoi_core.data.reader`'s ``Frame`` /
``View`` in OUR conventions (docs/dataset-format.md): metres; OpenCV cameras, ``K`` with pixel
(u, v) covering [u, u+1) × [v, v+1); ``cTw`` world → camera; labels 0 background, 1 hand,
2 object, 3 distractors; joints in the manopth 21 order, world frame; ``wTh`` the hand frame of
docs/hand.md; ``wTo`` the object's pose with its mesh in its own frame ``o``.

Conversions done here once (each loader says which it needs):

- **Pixel centres.** RealSense intrinsics (DexYCB, HO-3D) put pixel centres at integers (the
  librealsense convention: (0, 0) is the centre of the top-left pixel); ours put them at +0.5, so
  ``cx, cy`` gain 0.5 (:func:`k_from_integer_centres`) and so do the datasets' own 2D joints.
  Blender-rendered ObMan already uses the continuous convention (cx = 128 for 256 px).
- **OpenGL cameras.** HO-3D and ObMan store 3D points in an OpenGL camera frame (y up, looking
  down −z): OpenCV = ``OPENGL_TO_OPENCV`` @ OpenGL (flip y and z; a rotation, det +1).
- **Joint orders** to manopth's (``hoi_core.hand.skeleton``).
- **MANO parameters to the world frame**: the root rotation composes with the frame change; the
  translation needs MANO's rest wrist joint (from the user's MANO file), so without one it is left
  ``None`` and the dataset's own value is kept under ``hand.source``.

Untrusted pickles (HO-3D and ObMan meta) go through :class:`AnnotationUnpickler`: numpy arrays,
dtypes, numpy scalars and plain containers only; anything else is an InputError naming the file.
"""
from __future__ import annotations

import io
import pickle
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path

import numpy as np

from hoi_core.data import format as fmt
from hoi_core.errors import InputError
from hoi_core.geometry.transforms import is_rigid
from hoi_core.hand import skeleton
from hoi_core.hand.mano import _NUMPY_OK, ManoFiles, _latin1_encode  # noqa: F401 (ManoFiles re-exported)

OPENGL_TO_OPENCV = np.diag([1.0, -1.0, -1.0, 1.0])
# MANO's 16 kinematic joints as indices into the manopth 21 keypoints (inverse of the first 16 of
# skeleton.KEYPOINTS_FROM_JOINTS_AND_TIPS)
KP_OF_JOINT16 = np.argsort(skeleton.KEYPOINTS_FROM_JOINTS_AND_TIPS)[:16]
# a dataset whose 21 joints are "16 MANO joints, then tips thumb..pinky" (HO-3D): ours = theirs[this]
FROM_MANO16_TIPS = skeleton.KEYPOINTS_FROM_JOINTS_AND_TIPS
LABEL = fmt.LABELS


class SkipFrame(Exception):
    """A frame the loader leaves out, with the reason (counted and reported, never silent)."""

    def __init__(self, reason: str):
        super().__init__(reason)
        self.reason = reason


# ------------------------------------------------------------------------------------------ files
class AnnotationUnpickler(pickle.Unpickler):
    """Unpickler for dataset annotation files: numpy arrays / dtypes / scalars and the plain
    containers pickle builds without a class lookup (dict, list, tuple, str, bytes, numbers, None).
    Every other class is refused; nothing in the file is executed."""

    _EXTRA = {("numpy.core.numeric", "_frombuffer"), ("numpy._core.numeric", "_frombuffer"),
              ("builtins", "set"), ("builtins", "frozenset"), ("__builtin__", "set"),
              ("__builtin__", "frozenset")}

    def find_class(self, module, name):
        if (module, name) in _NUMPY_OK or (module, name) in self._EXTRA:
            return super().find_class(module, name)
        if (module, name) == ("_codecs", "encode"):
            return _latin1_encode
        raise pickle.UnpicklingError(
            f"refusing to load class {module}.{name} (annotation pickles may hold only numpy arrays "
            "and plain containers)")


def read_pickle(path):
    """An annotation pickle's content through :class:`AnnotationUnpickler` (latin1 for Python 2
    pickles); InputError naming the file on any problem."""
    p = Path(path)
    try:
        raw = p.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{p}: not found") from None
    except OSError as e:
        raise InputError(f"{p}: cannot read ({e})") from None
    try:
        return AnnotationUnpickler(io.BytesIO(raw), encoding="latin1").load()
    except Exception as e:  # a bad pickle can raise almost anything; all are "unreadable"
        raise InputError(f"{p}: not a readable annotation pickle ({type(e).__name__}: {e})") from None


def read_image(path, what: str, mode: str | None = None) -> np.ndarray:
    """An image as a numpy array (``mode`` "RGB" converts), InputError naming the file."""
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: missing ({what})")
    try:
        with Image.open(p) as im:
            im.load()
            if mode and im.mode != mode:
                im = im.convert(mode)
            return np.array(im)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise InputError(f"{p}: corrupt or unreadable {what} ({e})") from None


def image_size(path, what: str) -> tuple[int, int]:
    """(width, height) of an image file without decoding its pixels."""
    from PIL import Image, UnidentifiedImageError

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: missing ({what})")
    try:
        with Image.open(p) as im:
            return int(im.size[0]), int(im.size[1])
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise InputError(f"{p}: corrupt or unreadable {what} ({e})") from None


def read_npz(path, keys, what: str) -> dict:
    """Arrays ``keys`` of an .npz (never unpickled: ``allow_pickle=False``)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: missing ({what})")
    try:
        with np.load(p, allow_pickle=False) as z:
            missing = [k for k in keys if k not in z.files]
            if missing:
                raise InputError(f"{p}: has no {', '.join(missing)} (arrays: {', '.join(z.files)})")
            return {k: np.asarray(z[k]) for k in keys}
    except InputError:
        raise
    except Exception as e:
        raise InputError(f"{p}: unreadable {what} ({type(e).__name__}: {e})") from None


def read_obj(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N,3) float64 and triangles (F,3) int64 of a Wavefront OBJ (``v`` and ``f`` lines;
    polygons as fans; ``v/vt/vn`` and negative indices; everything else ignored)."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: missing (object mesh)")
    verts, faces = [], []
    try:
        with open(p, encoding="utf-8", errors="replace") as fh:
            for n, line in enumerate(fh, 1):
                if line.startswith("v "):
                    parts = line.split()
                    verts.append([float(x) for x in parts[1:4]])
                elif line.startswith("f "):
                    idx = []
                    for tok in line.split()[1:]:
                        i = int(tok.split("/")[0])
                        idx.append(i - 1 if i > 0 else len(verts) + i)
                    for k in range(1, len(idx) - 1):
                        faces.append((idx[0], idx[k], idx[k + 1]))
    except (ValueError, IndexError) as e:
        raise InputError(f"{p}:{n}: malformed OBJ line ({e})") from None
    except OSError as e:
        raise InputError(f"{p}: cannot read ({e})") from None
    v = np.asarray(verts, np.float64).reshape(-1, 3)
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    if not len(v) or not len(f):
        raise InputError(f"{p}: no triangles (an OBJ mesh needs 'v' and 'f' lines)")
    if f.min() < 0 or f.max() >= len(v) or not np.isfinite(v).all():
        raise InputError(f"{p}: face indices out of range or non-finite vertices")
    return v, f


# ------------------------------------------------------------------------------------ conventions
def k_from_integer_centres(fx, fy, cx, cy) -> np.ndarray:
    """Our K from intrinsics whose pixel centres are integers (RealSense): cx, cy + 0.5."""
    return np.array([[float(fx), 0.0, float(cx) + 0.5], [0.0, float(fy), float(cy) + 0.5], [0.0, 0.0, 1.0]])


def rigid(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = np.asarray(R, np.float64)
    T[:3, 3] = np.asarray(t, np.float64).reshape(3)
    return T


def inverse(T) -> np.ndarray:
    T = np.asarray(T, np.float64)
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def apply(T, p) -> np.ndarray:
    T = np.asarray(T, np.float64)
    return np.asarray(p, np.float64) @ T[:3, :3].T + T[:3, 3]


def check_rotation(R, where: str, tol: float = 1e-3) -> np.ndarray:
    """``R`` re-orthonormalised (float32 sources drift by ~1e-7) or InputError when it is not a
    rotation at all."""
    R = np.asarray(R, np.float64)
    if R.shape != (3, 3) or not np.isfinite(R).all():
        raise InputError(f"{where}: expected a finite 3x3 rotation, got shape {R.shape}")
    if not is_rigid(R, tol=tol):  # a looser tolerance than RIGID_TOL: float32 sources drift
        raise InputError(f"{where}: not a rotation matrix (R^T R != I or det <= 0)")
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def rotvec(R) -> np.ndarray:
    """Axis-angle (3,) of a rotation matrix (robust near 0 and pi)."""
    R = np.asarray(R, np.float64)
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    angle = np.arccos(c)
    if angle < 1e-8:
        return np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]]) / 2.0
    if np.pi - angle < 1e-4:
        # near pi: the axis is the dominant column of (R + I) / 2
        M = (R + np.eye(3)) / 2.0
        k = int(np.argmax(np.diag(M)))
        axis = M[:, k] / np.sqrt(max(M[k, k], 1e-16))
        axis /= np.linalg.norm(axis)
        return axis * angle
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    return w / (2.0 * np.sin(angle)) * angle


def project(K, cTw, points_w):
    """(N,2) pixel coordinates (our convention) and (N,) camera z of world points."""
    pc = apply(cTw, points_w)
    z = pc[:, 2]
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = (pc @ np.asarray(K, np.float64).T)[:, :2] / z[:, None]
    return uv, z


def wTh_from_joints(joints21, side: str) -> np.ndarray:
    """The hand frame ``wTh`` (docs/hand.md) from posed world joints (manopth order).

    ``frames.mTh`` builds ``h`` from the wrist, index1, middle1 and ring1 joints of the rest pose;
    in MANO these three finger roots are children of the wrist, so the posed ones are the rest ones
    moved rigidly by the root rotation and translation. The same construction on the posed joints
    therefore gives exactly ``frames.wTh(model, global_orient, betas, transl)`` (tested against it
    with a MANO-format file) — and needs no MANO file. This *is* ``frames.mTh``, called on the posed
    joints."""
    from hoi_core.hand.frames import mTh

    J = np.asarray(joints21, np.float64)
    if J.shape != (21, 3) or not np.isfinite(J).all():
        raise InputError(f"hand joints must be a finite (21, 3) array, got {J.shape}")
    model = {"joints_template": J[KP_OF_JOINT16], "joint_shapedirs": np.zeros((16, 3, 10)), "side": side}
    return mTh(model, np.zeros((1, 10)))[0]


def min_distance(a, b, chunk: int = 4096) -> float:
    """Smallest Euclidean distance between two point sets (chunked brute force, numpy only)."""
    a = np.asarray(a, np.float64)
    b = np.asarray(b, np.float64)
    best = np.inf
    bb = (b * b).sum(1)
    for s in range(0, len(a), chunk):
        x = a[s:s + chunk]
        d2 = (x * x).sum(1)[:, None] + bb[None] - 2.0 * x @ b.T
        best = min(best, float(d2.min()))
    return float(np.sqrt(max(best, 0.0)))


# ------------------------------------------------------------------------------------------- MANO
def rest_wrist(arrays: dict, betas) -> np.ndarray:
    be = np.zeros(10) if betas is None else np.asarray(betas, np.float64).reshape(10)
    return arrays["joints_template"][0] + arrays["joint_shapedirs"][0] @ be


def mano_to_frame(arrays: dict, global_orient, betas, transl, aTs) -> tuple[np.ndarray, np.ndarray]:
    """MANO root rotation / translation given in frame ``s`` → frame ``a`` (``aTs`` rigid 4×4):
    R_a = R_as R_s, t_a = R_as (J0 + t_s) + t_as − J0, J0 the rest wrist for ``betas``."""
    from hoi_core.hand.numpy_hand import rodrigues

    J0 = rest_wrist(arrays, betas)
    T = np.asarray(aTs, np.float64)
    Ra = T[:3, :3] @ rodrigues(np.asarray(global_orient, np.float64).reshape(3))
    ta = T[:3, :3] @ (J0 + np.asarray(transl, np.float64).reshape(3)) + T[:3, 3] - J0
    return rotvec(Ra), ta


def mano_mesh(arrays: dict, global_orient, hand_pose, betas, transl):
    """World vertices (778,3) and watertight faces (wrist closed, as the GF protocol's
    closed MANO faces) of a MANO hand, plus its 21 joints."""
    from hoi_core.hand.numpy_hand import forward_numpy

    v, j = forward_numpy(arrays, np.asarray(global_orient, np.float64), np.asarray(hand_pose, np.float64),
                         np.asarray(betas, np.float64), np.asarray(transl, np.float64))
    return (v, np.asarray(arrays["faces_closed"], np.int64)), j


# -------------------------------------------------------------------------------------- interface
@dataclass
class RealView:
    """One camera view of a real frame, in our conventions; images decode on first access."""

    name: str                       # our view folder name ("00", "01", ...)
    camera: str                     # the dataset's own camera name (serial) or "camera"
    K: np.ndarray                   # 3×3, our pixel convention
    cTw: np.ndarray                 # 4×4 world → OpenCV camera
    width: int
    height: int
    rgb_path: Path
    _rgb: object = None             # callable → (H,W,3) uint8
    _labels: object = None          # callable → (mask, instance) uint8, or None: no segmentation
    _depth: object = None           # callable → (H,W) float32 metres, or None: no depth
    joints2d_source: np.ndarray | None = None   # the dataset's own 2D joints (our convention)
    files: dict = field(default_factory=dict)

    @cached_property
    def rgb(self) -> np.ndarray:
        a = self._rgb()
        if a.shape != (self.height, self.width, 3):
            raise InputError(f"{self.rgb_path}: image is {a.shape}, expected {(self.height, self.width, 3)}")
        return a

    @cached_property
    def _mask_instance(self):
        return None if self._labels is None else self._labels()

    @property
    def mask(self) -> np.ndarray | None:
        """(H,W) uint8 labels 0 background, 1 hand, 2 object, 3 distractor; None without a segmentation."""
        mi = self._mask_instance
        return None if mi is None else mi[0]

    @property
    def instance(self) -> np.ndarray | None:
        """(H,W) uint8 instance ids (1 hand, 2 object, 4+k distractor k); None without a segmentation."""
        mi = self._mask_instance
        return None if mi is None else mi[1]

    @cached_property
    def depth(self) -> np.ndarray | None:
        """(H,W) float32 sensor depth in metres (camera z), 0 where the sensor had none; None if absent."""
        return None if self._depth is None else self._depth()

    @property
    def has_mask(self) -> bool:
        return self._labels is not None

    @property
    def has_depth(self) -> bool:
        return self._depth is not None


@dataclass
class RealFrame:
    """One frame (one time instant, all its cameras) of a real dataset, in our conventions."""

    id: str
    split: str
    kind: str
    views: list
    side: str
    joints3d_world: np.ndarray      # (21,3) manopth order, metres
    hand: dict                      # model, side, global_orient, hand_pose, betas, transl (world or None), source
    object: dict                    # name, category, id, wTo (4×4), mesh (v_o, f), mesh_path
    distractors: list = field(default_factory=list)    # [{name, category, id, wTo, mesh_path}]
    hand_mesh: tuple | None = None  # (vertices_w, faces) — only with the user's MANO file
    hand_mesh_note: str | None = None
    source: dict = field(default_factory=dict)

    @cached_property
    def wTh(self) -> np.ndarray:
        return wTh_from_joints(self.joints3d_world, self.side)

    @property
    def wTo(self) -> np.ndarray:
        return np.asarray(self.object["wTo"], np.float64)

    @property
    def joints3d_hand(self) -> np.ndarray:
        return apply(inverse(self.wTh), self.joints3d_world)

    def object_mesh(self, frame: str = "world"):
        v, f = self.object["mesh"]
        if frame == "object":
            return v, f
        vw = apply(self.wTo, v)
        return (apply(inverse(self.wTh), vw), f) if frame == "hand" else (vw, f)

    def joints2d(self, view: RealView):
        """(uv (21,2), z (21,), in_image (21,) bool) of the world joints seen by ``view``."""
        uv, z = project(view.K, view.cTw, self.joints3d_world)
        inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < view.width) & (uv[:, 1] >= 0) & (uv[:, 1] < view.height)
        return uv, z, inside

    def instances(self) -> list[dict]:
        """[{"id", "name", "class", ...}] as format.instance_table numbers them (no table: the real
        datasets do not label one)."""
        table = fmt.instance_table(len(self.distractors))
        out = []
        for inst in table:
            if inst["class"] == "table":
                continue
            d = dict(inst)
            if inst["name"] == "object":
                d.update(category=self.object["category"], object_id=self.object["id"],
                         wTo=self.wTo.tolist())
            elif inst["class"] == "distractor":
                k = int(inst["name"].split("_")[1])
                dd = self.distractors[k]
                d.update(category=dd["category"], object_id=dd["id"], wTo=np.asarray(dd["wTo"]).tolist())
            out.append(d)
        return out


class RealLoader:
    """Base of the dataset loaders: ``candidates()`` lists frame keys lazily in the split's order,
    ``load(key)`` returns a :class:`RealFrame` or raises :class:`SkipFrame` with its reason, and
    ``frames(limit)`` iterates the kept frames, counting the skipped ones in ``skipped``."""

    kind = "real"
    splits: tuple = ()
    selections: tuple = ("all",)
    options: tuple = ()              # loader-specific option names, beside mano/models/select

    def __init__(self, root, split: str, mano=None, models=None, select: str = "all", **options):
        self.root = Path(root).expanduser().resolve()
        if not self.root.is_dir():
            raise InputError(f"{self.kind}:{root}: not a folder")
        unknown = sorted(set(options) - set(self.options))
        if unknown:
            raise InputError(f"{self.kind}: unknown option(s) {', '.join(unknown)} (this loader takes "
                             f"{', '.join(('mano', 'models', 'select') + self.options)})")
        if select not in self.selections:
            raise InputError(f"{self.kind}: --select {select!r}: choose from {', '.join(self.selections)}")
        self.split = split
        self.select = select
        self.mano = None if mano in (None, "") else (mano if isinstance(mano, ManoFiles) else ManoFiles(mano))
        self.models = None if models in (None, "") else Path(models).expanduser().resolve()
        self.opts = options
        self.skipped: dict = {}
        self._mesh_cache: dict = {}

    # subclasses implement these two
    def candidates(self):
        raise NotImplementedError

    def load(self, key) -> RealFrame:
        raise NotImplementedError

    def frames(self, limit: int | None = None):
        """The kept frames in order; with ``limit`` it stops after that many (reading no further)."""
        if limit is not None and limit < 1:
            return
        n = 0
        for key in self.candidates():
            try:
                fr = self.load(key)
            except SkipFrame as s:
                self.skipped[s.reason] = self.skipped.get(s.reason, 0) + 1
                continue
            n += 1
            yield fr
            if limit is not None and n >= limit:
                return

    def absent(self) -> list[str]:
        """What OUR layout has that frames of this dataset cannot have (documented differences)."""
        out = ["normal.exr (no surface normals in a real capture)",
               "amodal/<name>.png (only visible masks are annotated)"]
        if self.mano is None:
            out.append("meshes/hand.ply (the hand mesh needs the user's MANO file: --mano)")
        return out

    def describe(self) -> dict:
        return {"kind": self.kind, "root": str(self.root), "split": self.split, "select": self.select,
                "mano": None if self.mano is None else self.mano.describe(),
                "models": None if self.models is None else str(self.models), "options": dict(self.opts)}

    def cached_mesh(self, path: Path, reader=read_obj):
        key = str(path)
        if key not in self._mesh_cache:
            self._mesh_cache[key] = reader(path)
        return self._mesh_cache[key]


def bool_option(value, name: str) -> bool:
    if isinstance(value, bool):
        return value
    s = str(value).strip().lower()
    if s in ("1", "true", "yes", "on", ""):
        return True
    if s in ("0", "false", "no", "off"):
        return False
    raise InputError(f"option {name}={value!r}: expected true/false")


def numeric_array(meta, key, shape, where):
    """``meta[key]`` as a finite float64 array of ``shape`` (None: any), None when absent; InputError
    naming ``where`` and the key otherwise (the annotation readers of HO-3D and ObMan)."""
    v = meta.get(key)
    if v is None:
        return None
    try:
        a = np.asarray(v, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: {key} is not numeric") from None
    if shape is not None and a.shape != shape:
        raise InputError(f"{where}: {key} has shape {a.shape}, expected {shape}")
    if not np.isfinite(a).all():
        raise InputError(f"{where}: {key} has non-finite values")
    return a
