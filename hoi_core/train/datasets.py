"""What the SVHO trainers and ``hoi reconstruct`` read from a rendered dataset.

Names and layout come from :mod:`hoi_core.data.format` (docs/dataset-format.md); TSDFs from
``hoi dataset sdf`` (``frames/<id>/sdf_<res>.npz`` with arrays ``hand``, ``object``). Every reader raises
:class:`InputError` naming the file and what is wrong (missing, corrupt, wrong size), never a bare
traceback and never a silently dropped sample.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from hoi_core.data import format as fmt
from hoi_core.errors import InputError

PARTS = ("hand", "object")


def sdf_name(res: int) -> str:
    return f"sdf_{int(res)}.npz"


def list_frames(dataset, split: str | None = None) -> list[Path]:
    """Complete frames of a dataset (``index.jsonl`` order; all frames when there is no index).

    Index lines that are not a JSON object with a plain string "id" are skipped with a warning
    (:func:`hoi_core.data.format.read_index`); a line without "split" is in split "train"."""
    if split == "all":
        split = None
    root = Path(dataset)
    if not root.is_dir():
        raise InputError(f"--dataset {root}: not a folder")
    frames_dir = root / fmt.FRAMES
    if not frames_dir.is_dir():
        raise InputError(f"--dataset {root}: no {fmt.FRAMES}/ folder (not a rendered dataset)")
    index = root / fmt.INDEX
    out = []
    if index.is_file():
        # the readers' rule (format.read_index): a bad line is logged and skipped, a repeated id dropped
        for rec in fmt.read_index(index):
            if split is not None and fmt.entry_split(rec) != split:
                continue
            out.append(frames_dir / rec["id"])
    else:
        if split is not None:
            raise InputError(f"--split {split}: {index} is missing, so frames have no split")
        out = sorted(p for p in frames_dir.iterdir() if p.is_dir() and not p.name.startswith(fmt.TEMP_PREFIX))
    return out


def load_sdf(frame: Path, res: int, part: str) -> np.ndarray:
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


def _read_json(path: Path, what: str):
    """The one JSON reader of the dataset side (:func:`hoi_core.result._read_json`): a missing file, bad
    UTF-8, bad JSON or nesting too deep for Python is an InputError naming the file."""
    from hoi_core.result import _read_json as read
    return read(Path(path), what)


def _matrix(x, shape, where: str) -> np.ndarray:
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{where}: not a numeric matrix") from None
    if a.shape != shape or not np.isfinite(a).all():
        raise InputError(f"{where}: expected a finite {shape} matrix, got shape {a.shape}")
    return a


def frame_wTh(frame: Path) -> np.ndarray:
    """The frame's hand-to-world transform (annotations.json, else scene.json hand.wTh)."""
    frame = Path(frame)
    ann = frame / fmt.ANNOTATIONS_JSON
    if ann.is_file():
        d = _read_json(ann, "annotations")
        try:
            return _matrix(fmt.annotations_wTh(d, str(ann)), (4, 4), f"{ann}: hand.wTh")
        except KeyError:
            pass
    scene = _read_json(frame / fmt.SCENE_JSON, "the frame's SceneSpec")
    try:
        return _matrix(scene["hand"]["wTh"], (4, 4), f"{frame / fmt.SCENE_JSON}: hand.wTh")
    except (KeyError, TypeError):
        raise InputError(f"{frame}: no wTh in {fmt.ANNOTATIONS_JSON} or {fmt.SCENE_JSON}") from None


def frame_hand(frame: Path) -> dict:
    """The annotated hand of a frame: {"hand_pose" (45,), "betas" (10,), "side", "global_orient" (3,),
    "transl" (3,)} (the last two zeros when absent)."""
    path = Path(frame) / "annotations.json"
    d = _read_json(path, "annotations")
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
    if side not in ("right", "left"):
        raise InputError(f"{path}: hand.side {side!r} is not right or left")
    return {"hand_pose": hp, "betas": be, "side": side, "global_orient": go, "transl": tr}


def view_names(frame: Path) -> list[str]:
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


def _read_png(path: Path, what: str, mode: str) -> np.ndarray:
    from PIL import Image, UnidentifiedImageError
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


def load_view(frame: Path, name: str, with_mask: bool = False) -> ViewData:
    vdir = Path(frame) / "views" / name
    if not vdir.is_dir():
        have = ", ".join(view_names(frame)) if (Path(frame) / "views").is_dir() else "none"
        raise InputError(f"view {name!r}: {vdir} not found (views in this frame: {have})")
    cam = _read_json(vdir / fmt.CAMERA_JSON, "the view's camera")
    where = str(vdir / fmt.CAMERA_JSON)
    try:
        W, H = int(cam["width"]), int(cam["height"])
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{where}: needs integer width and height") from None
    K = _matrix(cam.get("K"), (3, 3), f"{where}: K")
    cTw = _matrix(cam.get("cTw"), (4, 4), f"{where}: cTw")
    img_path = vdir / fmt.RGB_PNG
    img = _read_png(img_path, "RGB image", "RGB")
    if img.shape[:2] != (H, W):
        raise InputError(f"{img_path}: image is {img.shape[1]}×{img.shape[0]}, camera.json says {W}×{H}")
    mask = None
    if with_mask:
        mp = vdir / fmt.MASK_PNG
        mask = _read_png(mp, "mask", "L")
        if mask.shape[:2] != (H, W):
            raise InputError(f"{mp}: mask is {mask.shape[1]}×{mask.shape[0]}, camera.json says {W}×{H}")
    return ViewData(name, img, K, cTw, W, H, img_path, mask)
