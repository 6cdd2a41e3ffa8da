"""The dataset access layer: validated, path-based loaders of a dataset folder's frames.

Every reader of a dataset frame goes through here: the trainers (``hoi_core.train``), inference
(``hoi_core.infer``), the evaluators (``hoi_core.eval``), ``hoi result from-frame``
(:mod:`hoi_core.data.ground_truth`), ``hoi dataset sdf`` (:mod:`hoi_core.data.sdf`), the SDF bank, and
the object API :mod:`hoi_core.data.reader` (``Dataset`` / ``Frame`` / ``View``). Real datasets
(DexYCB, HO-3D, ObMan: :mod:`hoi_core.data.real`) are imported into this layout first and are then
read by the same functions.

Names and layout come from :mod:`hoi_core.data.format` (docs/dataset-format.md). Every loader raises
:class:`InputError` naming the file and what is wrong (missing, corrupt, wrong size), never a bare
traceback and never a silently dropped sample. Standard library + numpy at import time (Pillow only
inside :func:`load_view`), so the Blender extension can vendor it.

The rules, once:

* **frames** (:func:`list_frames`): with an ``index.jsonl``, its entries in file order under
  :func:`hoi_core.data.format.read_index`'s rule (a line that is not a JSON object with a plain string
  ``"id"`` is skipped and logged; a repeated id keeps its first line); a line without ``"split"`` is in
  split ``"train"``. Without an index, every frame folder (sorted, temporary ``.tmp-*`` folders left out)
  with no split, so asking for a split is an error there.
* **wTh** (:func:`frame_wTh`): ``annotations.json``'s ``hand.wTh`` when that file exists and has it,
  else ``scene.json``'s (the SceneSpec the frame was rendered from — the renderer writes the same
  values to both — or a real import's / the add-on's frame description). A file that exists but is
  corrupt is an InputError naming it; so is no ``hand.wTh`` in either.
* **side** (:func:`frame_side`): ``scene.json``'s ``hand.side``; ``"right"`` when the frame has no
  ``scene.json`` or it names no side; a corrupt file or another value is an InputError naming it.
  (:func:`frame_hand`, the annotated hand parameters for training and evaluation, has its own
  ``side`` from ``annotations.json``.)
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hoi_core.data import format as fmt
from hoi_core.errors import InputError

PARTS = ("hand", "object")
SIDES = ("right", "left")


def sdf_name(res: int) -> str:
    """``sdf_<res>.npz``: a frame's TSDF file (written by ``hoi dataset sdf``)."""
    return f"sdf_{int(res)}.npz"


#: The one JSON reader of the dataset side (:func:`hoi_core.data.format.read_json`, standard library
#: only so the renderer and the extension share it): a missing file, bad UTF-8, bad JSON or nesting too
#: deep for Python is an InputError naming the file (``what`` says what the file is for).
read_json = fmt.read_json


# ------------------------------------------------------------------------------------------ frames
def frame_folders(dataset) -> list[Path]:
    """Every frame folder of ``dataset/frames`` (sorted; temporary ``.tmp-*`` and hidden folders left
    out), whatever the index says."""
    frames_dir = Path(dataset) / fmt.FRAMES
    if not frames_dir.is_dir():
        raise InputError(f"{dataset}: not a dataset folder (no {fmt.FRAMES}/ inside)")
    return sorted(p for p in frames_dir.iterdir() if p.is_dir() and not p.name.startswith("."))


def index_entries(dataset) -> list[dict] | None:
    """The entries of ``dataset/index.jsonl`` (:func:`hoi_core.data.format.read_index`: bad lines
    skipped and logged, a repeated id dropped), or None when the dataset has no index."""
    index = Path(dataset) / fmt.INDEX
    return fmt.read_index(index) if index.is_file() else None


def list_frames(dataset, split: str | None = None) -> list[Path]:
    """Complete frames of a dataset (the module's rule: ``index.jsonl`` order, de-duplicated, a line
    without ``"split"`` in ``"train"``; every frame folder when there is no index). ``split`` None or
    ``"all"``: every frame."""
    if split == "all":
        split = None
    root = Path(dataset)
    if not root.is_dir():
        raise InputError(f"--dataset {root}: not a folder")
    frames_dir = root / fmt.FRAMES
    if not frames_dir.is_dir():
        raise InputError(f"--dataset {root}: no {fmt.FRAMES}/ folder (not a rendered dataset)")
    entries = index_entries(root)
    if entries is None:
        if split is not None:
            raise InputError(f"--split {split}: {root / fmt.INDEX} is missing, so frames have no split")
        return frame_folders(root)
    return [frames_dir / e["id"] for e in entries if split is None or fmt.entry_split(e) == split]


# ------------------------------------------------------------------------------------------ TSDFs
def load_sdf(frame, res: int, part: str) -> np.ndarray:
    """The (res, res, res) float32 TSDF ``part`` ("hand" / "object") of ``frame/sdf_<res>.npz``."""
    path = Path(frame) / sdf_name(res)
    if not path.is_file():
        raise InputError(f"{path}: missing (run `hoi dataset sdf DATASET --res {res}` first)")
    try:
        with np.load(path) as z:
            if part not in z.files:
                raise InputError(f"{path}: has no array {part!r} (arrays: {', '.join(z.files)})")
            a = np.asarray(z[part], dtype=np.float32)
    except InputError:
        raise
    except Exception as e:
        raise InputError(f"{path}: unreadable ({e})") from None
    if a.shape != (res, res, res):
        raise InputError(f"{path}: array {part!r} has shape {a.shape}, expected {(res, res, res)}")
    if not np.isfinite(a).all():
        raise InputError(f"{path}: array {part!r} has non-finite values")
    return a


def frames_with_sdf(dataset, res: int, split: str | None = None) -> list[Path]:
    """Frames with ``sdf_<res>.npz`` of one dataset folder or of several (a list), in order."""
    if isinstance(dataset, (list, tuple)):
        if not dataset:
            raise InputError("--dataset: give at least one dataset folder")
        return [f for d in dataset for f in frames_with_sdf(d, res, split)]
    frames = list_frames(dataset, split)
    have = [f for f in frames if (f / sdf_name(res)).is_file()]
    if not have:
        raise InputError(f"--dataset {dataset}: no frame has {sdf_name(res)}"
                         + (f" in split {split!r}" if split else "")
                         + f" (run `hoi dataset sdf {dataset} --res {res}`)")
    return have


# ------------------------------------------------------------------------------------------ the hand
def matrix(x, shape, where: str) -> np.ndarray:
    """``x`` as a finite float64 array of ``shape``, or an InputError naming ``where``."""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: not a numeric matrix") from None
    if a.shape != shape or not np.isfinite(a).all():
        raise InputError(f"{where}: expected a finite {shape} matrix, got shape {a.shape}")
    return a


_matrix = matrix


def frame_hand_entry(frame) -> tuple[Path, dict]:
    """(the file it came from, the frame's ``hand`` entry) under the module's rule: ``annotations.json``
    when it exists and its ``hand`` has ``wTh``, else ``scene.json``. InputError when a file that exists
    is corrupt, or when neither has ``hand.wTh``."""
    frame = Path(frame)
    ann = frame / fmt.ANNOTATIONS_JSON
    if ann.is_file():
        d = read_json(ann, "annotations")
        try:
            fmt.annotations_wTh(d, str(ann))
            return ann, d["hand"]
        except KeyError:
            pass
    scene = frame / fmt.SCENE_JSON
    d = read_json(scene, "the frame's SceneSpec")
    hand = d.get("hand") if isinstance(d, dict) else None
    if not isinstance(hand, dict) or "wTh" not in hand:
        raise InputError(f"{frame}: no wTh in {fmt.ANNOTATIONS_JSON} or {fmt.SCENE_JSON}")
    return scene, hand


def frame_wTh(frame) -> np.ndarray:
    """The frame's hand-to-world transform, a finite 4×4 (the module's hand rule)."""
    path, hand = frame_hand_entry(frame)
    return matrix(hand["wTh"], (4, 4), f"{path}: hand.wTh")


def frame_side(frame) -> str:
    """The frame's hand side, ``"right"`` or ``"left"``: ``scene.json``'s ``hand.side`` (the input's own
    description — a render's SceneSpec, a real import's or the add-on's frame — so inference never
    reads the annotations for it). No ``scene.json``, or no ``hand.side`` in it: ``"right"``. A
    ``scene.json`` that is corrupt, or a side that is neither, is an InputError naming the file."""
    path = Path(frame) / fmt.SCENE_JSON
    if not path.exists():
        return "right"
    d = read_json(path, "the frame's SceneSpec")
    hand = d.get("hand") if isinstance(d, dict) else None
    if hand is None:
        return "right"
    if not isinstance(hand, dict):
        raise InputError(f"{path}: hand: expected an object, got {type(hand).__name__}")
    side = hand.get("side", "right")
    if side not in SIDES:
        raise InputError(f"{path}: hand.side {side!r} is not right or left")
    return side


def frame_hand(frame) -> dict:
    """The annotated hand of a frame (``annotations.json``, training and evaluation only):
    {"hand_pose" (45,), "betas" (10,), "side", "global_orient" (3,), "transl" (3,)} (the last two zeros
    when absent)."""
    path = Path(frame) / fmt.ANNOTATIONS_JSON
    d = read_json(path, "annotations")
    try:
        h = d["hand"]
        hp = np.asarray(h["hand_pose"], np.float64)
        be = np.asarray(h.get("betas", np.zeros(10)), np.float64)
        side = str(h.get("side", "right"))
        go = np.asarray(h.get("global_orient", np.zeros(3)), np.float64).reshape(3)
        tr = np.asarray(h.get("transl", np.zeros(3)), np.float64).reshape(3)
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{path}: needs hand.hand_pose (45) and hand.betas (10)") from None
    if hp.shape != (45,) or be.shape != (10,) or not (np.isfinite(hp).all() and np.isfinite(be).all()):
        raise InputError(f"{path}: hand.hand_pose must be 45 and hand.betas 10 finite numbers")
    if side not in SIDES:
        raise InputError(f"{path}: hand.side {side!r} is not right or left")
    return {"hand_pose": hp, "betas": be, "side": side, "global_orient": go, "transl": tr}


# ------------------------------------------------------------------------------------------ meshes
def mesh_path(frame, part: str) -> Path:
    """``frame/meshes/<part>.ply`` (world frame, metres)."""
    return Path(frame) / (fmt.HAND_PLY if part == "hand" else fmt.OBJECT_PLY)


def load_mesh(frame, part: str, space: str = "world") -> tuple[np.ndarray, np.ndarray]:
    """(vertices (N,3) float64, faces (F,3) int64) of the frame's ``part`` mesh through the one PLY
    reader (:func:`hoi_core.data.ply.read_ply`), in the world frame (as stored) or, ``space="hand"``,
    mapped by ``inverse(wTh)`` (:func:`frame_wTh`). Vertices are the file's values (float64
    arithmetic; :func:`hoi_core.result.read_ply` gives the same mesh as a float32 ``Mesh``).
    InputError naming the file when it is missing or malformed."""
    from hoi_core.data.ply import read_ply

    if space not in ("world", "hand"):
        raise ValueError(f"space must be 'world' or 'hand', got {space!r}")
    path = mesh_path(frame, part)
    if not path.is_file():
        raise InputError(f"{path}: missing (the frame's {part} mesh, world frame)")
    m = read_ply(path)
    v = np.asarray(m.vertices, dtype=np.float64)
    if space == "hand":
        hTw = np.linalg.inv(frame_wTh(frame))
        v = v @ hTw[:3, :3].T + hTw[:3, 3]
    return v, np.asarray(m.faces, dtype=np.int64)


# ------------------------------------------------------------------------------------------ views
def view_names(frame) -> list[str]:
    """The frame's view folder names (``"00"``, ``"01"``, ...), sorted."""
    vdir = Path(frame) / "views"
    if not vdir.is_dir():
        raise InputError(f"{vdir}: missing (the frame's views)")
    return sorted(d.name for d in vdir.iterdir() if d.is_dir())


@dataclass
class ViewData:
    name: str
    image: np.ndarray        # (H, W, 3) uint8
    K: np.ndarray
    cTw: np.ndarray
    width: int
    height: int
    image_path: Path
    mask: np.ndarray | None = None


def read_png(path: Path, what: str, mode: str) -> np.ndarray:
    """An 8-bit image as an array (``mode`` "RGB": (H,W,3); else single channel), or an InputError
    naming the file when it is missing, corrupt or unreadable."""
    from PIL import Image, UnidentifiedImageError
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: missing ({what})")
    try:
        with Image.open(path) as im:
            im.load()
            if mode == "RGB":
                im = im.convert("RGB")
            elif im.mode not in ("L", "P", "I", "I;16"):
                im = im.convert("L")
            return np.asarray(im)
    except (UnidentifiedImageError, OSError, SyntaxError, ValueError) as e:
        raise InputError(f"{path}: corrupt or unreadable {what} ({e})") from None


_read_png = read_png


def load_camera(vdir) -> tuple[np.ndarray, np.ndarray, int, int]:
    """(K, cTw, width, height) of a view folder's ``camera.json``."""
    path = Path(vdir) / fmt.CAMERA_JSON
    cam = read_json(path, "the view's camera")
    where = str(path)
    try:
        W, H = int(cam["width"]), int(cam["height"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{where}: needs integer width and height") from None
    K = matrix(cam.get("K"), (3, 3), f"{where}: K")
    cTw = matrix(cam.get("cTw"), (4, 4), f"{where}: cTw")
    return K, cTw, W, H


def load_view(frame, name: str, with_mask: bool = False) -> ViewData:
    """View ``name`` of a frame: its camera and RGB image (and class mask), sizes checked."""
    vdir = Path(frame) / "views" / name
    if not vdir.is_dir():
        have = ", ".join(view_names(frame)) if (Path(frame) / "views").is_dir() else "none"
        raise InputError(f"view {name!r}: {vdir} not found (views in this frame: {have})")
    K, cTw, W, H = load_camera(vdir)
    img_path = vdir / fmt.RGB_PNG
    img = read_png(img_path, "RGB image", "RGB")
    if img.shape[:2] != (H, W):
        raise InputError(f"{img_path}: image is {img.shape[1]}×{img.shape[0]}, camera.json says {W}×{H}")
    mask = None
    if with_mask:
        mp = vdir / fmt.MASK_PNG
        mask = read_png(mp, "mask", "L")
        if mask.shape[:2] != (H, W):
            raise InputError(f"{mp}: mask is {mask.shape[1]}×{mask.shape[0]}, camera.json says {W}×{H}")
    return ViewData(name, img, K, cTw, W, H, img_path, mask)
