"""A rendered dataset as objects: frames, views, cameras, annotations, every pass (EXR included).

::

    ds = Dataset("out/demo")                 # the frames of hoi_core.data.frames.list_frames's rule
    fr = ds.frame(ds.ids[0])                 # or ds[0]; ds.split("train")
    v = fr.views[0]
    v.rgb (H,W,3) uint8, v.mask (H,W) uint8, v.depth (H,W) float32 m, v.normal (H,W,3) float32,
    v.K (3,3), v.cTw (4,4), v.joints2d (21,2)
    fr.annotations, fr.scene, fr.wTh, fr.side, fr.wTo, fr.joints3d_world, fr.hand_mesh(), fr.object_mesh()

The object API over the dataset access layer :mod:`hoi_core.data.frames` (its rules for the frame list,
``wTh`` and the side; path-based loaders the trainers and evaluators use). Layout and conventions:
hoi_core/data/format.py and docs/dataset-format.md.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from functools import cached_property

import numpy as np

from hoi_core.data import format as fmt
from hoi_core.data import frames, ply
from hoi_core.errors import InputError


def read_png(path, key: str = "") -> np.ndarray:
    from PIL import Image

    with Image.open(path) as im:
        a = np.array(im)
    if key == "rgb" and a.ndim == 3 and a.shape[2] == 4:
        a = a[..., :3]
    return a


def read_exr(path, key: str) -> np.ndarray:
    """depth.exr → (H,W) float32; normal.exr → (H,W,3) float32. Either version's channel names
    (version 2: depth "Y", normals "R,G,B"; version 1: "Z" and "X,Y,Z")."""
    import OpenEXR

    with OpenEXR.File(os.fspath(path), separate_channels=True) as f:
        ch = {n: np.asarray(c.pixels) for n, c in f.parts[0].channels.items()}
    options = ((fmt.DEPTH_CHANNELS, fmt.DEPTH_CHANNELS_V1) if key == "depth"
               else (fmt.NORMAL_CHANNELS, fmt.NORMAL_CHANNELS_V1))
    for names in options:
        if all(n in ch for n in names):
            break
    else:
        raise InputError(f"{path}: has channels {sorted(ch)}; a {key} EXR needs "
                         + " or ".join(",".join(o) for o in options))
    if key == "depth":
        return ch[names[0]].astype(np.float32, copy=False)
    return np.stack([ch[n] for n in names], axis=-1).astype(np.float32, copy=False)


def read_ply(path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices (N,3) float32 and faces (F,3) int64 of a frame's ``meshes/*.ply``.

    The one PLY reader (:func:`hoi_core.data.ply.read_ply`): any PLY form; raises
    :class:`~hoi_core.data.ply.PlyError` (an ``InputError`` naming the file) when the file is
    malformed, truncated or not a usable triangle mesh (no vertices, NaN, faces out of range)."""
    m = ply.read_ply(path)
    return m.vertices.astype(np.float32), m.faces


@dataclass
class View:
    """One camera view of a frame; images load lazily on first access."""

    dir: str
    index: int
    camera: dict
    annotation: dict = field(default_factory=dict)

    @property
    def K(self) -> np.ndarray:
        return np.asarray(self.camera["K"], dtype=np.float64)

    @property
    def cTw(self) -> np.ndarray:
        return np.asarray(self.camera["cTw"], dtype=np.float64)

    @property
    def size(self) -> tuple[int, int]:
        """(width, height)."""
        return int(self.camera["width"]), int(self.camera["height"])

    @cached_property
    def rgb(self) -> np.ndarray:
        return read_png(os.path.join(self.dir, fmt.RGB_PNG), "rgb")

    @cached_property
    def mask(self) -> np.ndarray:
        return read_png(os.path.join(self.dir, fmt.MASK_PNG), "mask")

    @cached_property
    def depth(self) -> np.ndarray:
        return read_exr(os.path.join(self.dir, fmt.DEPTH_EXR), "depth")

    @cached_property
    def normal(self) -> np.ndarray:
        return read_exr(os.path.join(self.dir, fmt.NORMAL_EXR), "normal")

    @property
    def joints2d(self) -> np.ndarray:
        return np.asarray(self.annotation["joints2d"], dtype=np.float64)

    @cached_property
    def instance(self) -> np.ndarray:
        """(H,W) uint8 instance ids (format version 2; InputError on a version-1 view)."""
        p = os.path.join(self.dir, fmt.INSTANCE_PNG)
        if not os.path.isfile(p):
            raise InputError(f"{p}: missing (version-1 datasets have class masks only; re-render for instances)")
        return read_png(p, "instance")

    def amodal(self, name: str) -> np.ndarray:
        """(H,W) bool amodal mask of instance ``name`` ("hand", "object", "distractor_00", ...)."""
        p = os.path.join(self.dir, fmt.amodal_png(name))
        if not os.path.isfile(p):
            raise InputError(f"{p}: missing (no amodal mask of {name!r}; version-1 datasets have none)")
        return read_png(p, "amodal") > 127

    @property
    def instances(self) -> list[dict]:
        """Per-instance statistics of this view (version 2): id, name, bbox_visib, bbox_obj, px_count_*,
        visib_fract (docs/dataset-format.md)."""
        return list(self.annotation.get("instances", []))


class Frame:
    def __init__(self, root: str, frame_id: str):
        self.root, self.id = root, frame_id
        self.dir = fmt.frame_dir(root, frame_id)
        if not os.path.isdir(self.dir):
            raise InputError(f"{self.dir}: frame folder not found")
        self.annotations = _load_json(os.path.join(self.dir, fmt.ANNOTATIONS_JSON))
        self.scene = _load_json(os.path.join(self.dir, fmt.SCENE_JSON))
        av_list = self.annotations.get("views") if isinstance(self.annotations, dict) else None
        if not isinstance(av_list, list):
            raise InputError(f"{os.path.join(self.dir, fmt.ANNOTATIONS_JSON)}: needs a 'views' list (one entry per view)")
        views = []
        for i, av in enumerate(av_list):
            vdir = os.path.join(self.dir, "views", fmt.view_name(i))
            views.append(View(vdir, i, _load_json(os.path.join(vdir, fmt.CAMERA_JSON)), av))
        self.views = views

    @property
    def split(self) -> str:
        return self.annotations.get("split", "train")

    @property
    def instances(self) -> list[dict]:
        """The frame's instances [{"id", "name", "class", ...}] (version 2; [] for version 1)."""
        return list(self.annotations.get("instances", []))

    @property
    def wTh(self) -> np.ndarray:
        """Hand-to-world (4×4), the layer's rule (:func:`hoi_core.data.frames.frame_wTh`):
        ``annotations.json``'s ``hand.wTh``, else ``scene.json``'s; an InputError when neither has it."""
        hand = self.annotations.get("hand") if isinstance(self.annotations, dict) else None
        if isinstance(hand, dict) and "wTh" in hand:
            return frames.matrix(hand["wTh"], (4, 4), f"{os.path.join(self.dir, fmt.ANNOTATIONS_JSON)}: hand.wTh")
        return frames.frame_wTh(self.dir)

    @property
    def side(self) -> str:
        """``"right"`` or ``"left"`` (:func:`hoi_core.data.frames.frame_side`: ``scene.json``'s
        ``hand.side``, right when it names none)."""
        return frames.frame_side(self.dir)

    @property
    def wTo(self) -> np.ndarray:
        return np.asarray(self.annotations["object"]["wTo"], dtype=np.float64)

    @property
    def joints3d_world(self) -> np.ndarray:
        return np.asarray(self.annotations["hand"]["joints3d_world"], dtype=np.float64)

    @property
    def joints3d_hand(self) -> np.ndarray:
        return np.asarray(self.annotations["hand"]["joints3d_hand"], dtype=np.float64)

    def hand_mesh(self, frame: str = "world"):
        """(vertices, faces) of the hand in the world frame ("world") or the hand frame ("hand")."""
        v, f = read_ply(os.path.join(self.dir, fmt.HAND_PLY))
        return (_apply(np.linalg.inv(self.wTh), v), f) if frame == "hand" else (v, f)

    def object_mesh(self, frame: str = "world"):
        """(vertices, faces) of the target object in the world frame or the hand frame ("hand")."""
        v, f = read_ply(os.path.join(self.dir, fmt.OBJECT_PLY))
        return (_apply(np.linalg.inv(self.wTh), v), f) if frame == "hand" else (v, f)

    def __repr__(self) -> str:
        return f"Frame({self.id!r}, {len(self.views)} views, split={self.split!r})"


class Dataset:
    """The complete frames of a rendered dataset folder, in index order."""

    def __init__(self, root):
        self.root = os.path.abspath(os.fspath(root))
        info_path = os.path.join(self.root, fmt.DATASET_JSON)
        if not os.path.isfile(info_path):
            raise InputError(f"{self.root}: not a dataset (no {fmt.DATASET_JSON}); render a job into it first")
        self.info = _load_json(info_path)
        got = self.info.get("format") if isinstance(self.info, dict) else None
        if got != fmt.FORMAT:
            raise InputError(f"{info_path}: format {got!r}, expected {fmt.FORMAT!r}")
        self.version = fmt.check_version(self.info, info_path)
        # the layer's rule (hoi_core.data.frames.list_frames): index.jsonl's entries (a line that is
        # not a JSON object with a plain string "id" is skipped and logged, a repeated id dropped, no
        # "split" means "train"); without an index, every frame folder, with no split
        entries = frames.index_entries(self.root)
        self.has_index = entries is not None
        if entries is None:
            entries = ([{"id": p.name} for p in frames.frame_folders(self.root)]
                       if os.path.isdir(os.path.join(self.root, fmt.FRAMES)) else [])
        self.entries = entries

    @property
    def ids(self) -> list[str]:
        return [e["id"] for e in self.entries]

    def split(self, name: str) -> list[str]:
        """Ids of split ``name`` (``"all"``: every frame); an InputError when the dataset has no index."""
        if name == "all":
            return self.ids
        if not self.has_index:
            raise InputError(f"split {name}: {os.path.join(self.root, fmt.INDEX)} is missing, so frames have no split")
        return [e["id"] for e in self.entries if fmt.entry_split(e) == name]

    def frame(self, frame_id: str) -> Frame:
        return Frame(self.root, frame_id)

    def __len__(self) -> int:
        return len(self.entries)

    def __getitem__(self, i: int) -> Frame:
        return self.frame(self.entries[i]["id"])

    def __iter__(self):
        for e in self.entries:
            yield self.frame(e["id"])


def _apply(T, p):
    return np.asarray(p, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def _load_json(path):
    """The layer's one JSON reader (:func:`hoi_core.data.frames.read_json`): an InputError naming the
    file when it is missing, unreadable, not UTF-8, not JSON or nested too deeply."""
    return frames.read_json(path, os.path.basename(os.fspath(path)))
