"""The on-disk dataset layout, version 1, in one place (docs/dataset-format.md explains it).

Standard library only: ``render_jobs`` (inside Blender) writes with these names and
``hoi_core.data.reader`` / ``check`` read with them.

::

    DIR/
      dataset.json            {"format": "hoi-dataset", "version": 1, "labels": {...}, ...}
      job.toml, plan.json     the planned job (hoi plan)
      plan/000000/...         the planned SceneSpecs and meshes
      textures/<name>.png     image textures and backgrounds the specs reference ("skimage:<name>")
      index.jsonl             one JSON line per COMPLETE frame: {"id", "split", "views", ...}
      errors.jsonl            one JSON line per failed frame attempt: {"id", "error", "traceback"}
      frames/000000/
        scene.json            the SceneSpec this frame was rendered from (mesh paths rewritten)
        annotations.json      hand parameters, wTh, wTo, joints (world, hand, per view 2D), objects
        meshes/hand.ply       hand mesh, WORLD frame, metres (binary little-endian PLY)
        meshes/object.ply     target object mesh, WORLD frame, metres
        views/00/
          rgb.png             8-bit sRGB, H x W x 3
          mask.png            uint8 labels (LABELS), H x W
          depth.exr           float32 channel "Z": camera-frame z in metres; DEPTH_BACKGROUND where
                              nothing was hit
          normal.exr          float32 channels "X","Y","Z": unit normals in the OpenCV camera
                              frame (facing the camera: z < 0 for visible surfaces); 0 background
          camera.json         {"K", "cTw", "width", "height", "name"}
      frames/.tmp-000000/     a frame being written (never read; removed on restart)
"""
from __future__ import annotations

import json
import os

from hoi_core.errors import InputError

FORMAT = "hoi-dataset"
VERSION = 1

LABELS = {"background": 0, "hand": 1, "object": 2, "distractor": 3, "table": 4}
LABEL_NAMES = {v: k for k, v in LABELS.items()}
DEPTH_BACKGROUND = 0.0  # depth.exr value where no surface was hit (mask == 0)
NORMAL_BACKGROUND = (0.0, 0.0, 0.0)

DATASET_JSON = "dataset.json"
PLAN_JSON = "plan.json"
PLAN_FORMAT = "hoi-plan"
PLAN_VERSION = 1
JOB_TOML = "job.toml"
INDEX = "index.jsonl"
ERRORS = "errors.jsonl"
FRAMES = "frames"
TEXTURES = "textures"
TEMP_PREFIX = ".tmp-"

SCENE_JSON = "scene.json"
ANNOTATIONS_JSON = "annotations.json"
HAND_PLY = "meshes/hand.ply"
OBJECT_PLY = "meshes/object.ply"
FRAME_FILES = (SCENE_JSON, ANNOTATIONS_JSON, HAND_PLY, OBJECT_PLY)

RGB_PNG = "rgb.png"
MASK_PNG = "mask.png"
DEPTH_EXR = "depth.exr"
NORMAL_EXR = "normal.exr"
CAMERA_JSON = "camera.json"
VIEW_FILES = (RGB_PNG, MASK_PNG, DEPTH_EXR, NORMAL_EXR, CAMERA_JSON)
DEPTH_CHANNELS = ("Z",)
NORMAL_CHANNELS = ("X", "Y", "Z")


def dataset_info() -> dict:
    """The content of DIR/dataset.json."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "labels": dict(LABELS),
        "depth": {"unit": "m", "kind": "camera-z", "background": DEPTH_BACKGROUND},
        "normal": {"frame": "camera-opencv", "background": list(NORMAL_BACKGROUND)},
        "camera": {"convention": "opencv", "pixel_centre": 0.5, "extrinsics": "cTw"},
    }


def view_name(i: int) -> str:
    return f"{int(i):02d}"


def frame_dir(root, frame_id: str) -> str:
    return os.path.join(os.fspath(root), FRAMES, frame_id)


def temp_frame_dir(root, frame_id: str) -> str:
    return os.path.join(os.fspath(root), FRAMES, TEMP_PREFIX + frame_id)


def view_dir(root, frame_id: str, i: int) -> str:
    return os.path.join(frame_dir(root, frame_id), "views", view_name(i))


def textures_dir(root) -> str:
    return os.path.join(os.fspath(root), TEXTURES)


def annotations_wTh(annotations: dict, where: str = ANNOTATIONS_JSON):
    """``wTh`` (4×4 nested list) of a frame's annotations (``annotations["hand"]["wTh"]``).

    The one place that knows where the hand-to-world transform lives in ``annotations.json``.
    Raises ``KeyError`` naming ``where`` when it is absent.
    """
    try:
        return annotations["hand"]["wTh"]
    except (KeyError, TypeError):
        raise KeyError(f"{where}: no hand.wTh") from None


class PlanError(InputError):
    """A planned folder whose ``plan.json`` is missing or malformed (the message names the file)."""


def read_plan(root) -> dict:
    """Read and check ``ROOT/plan.json`` (written by ``hoi plan``); the one reader of the plan format,
    used by the planner and by the renderer (standard library only, so it runs inside Blender).

    Each frame needs string ``id`` (a plain, unique folder name) and ``scene``; ``split`` and
    ``index`` are optional for readers. Raises :class:`PlanError`.
    """
    root = str(root)
    path = os.path.join(root, PLAN_JSON)
    try:
        with open(path, encoding="utf-8") as f:
            doc = json.load(f)
    except FileNotFoundError:
        raise PlanError(f"{path}: not found — no plan.json (run `hoi plan JOB.toml --out {root}` first)") from None
    except (OSError, json.JSONDecodeError) as e:
        raise PlanError(f"{path}: cannot read: {e}") from None
    if not isinstance(doc, dict) or doc.get("format") != PLAN_FORMAT:
        fmt_ = doc.get("format") if isinstance(doc, dict) else None
        raise PlanError(f"{path}: not a {PLAN_FORMAT} file (format {fmt_!r})")
    if doc.get("version") != PLAN_VERSION:
        raise PlanError(f"{path}: unsupported plan version {doc.get('version')!r} (this reader knows {PLAN_VERSION})")
    frames = doc.get("frames")
    if not isinstance(frames, list):
        raise PlanError(f"{path}: 'frames' must be a list")
    seen = set()
    for k, fr in enumerate(frames):
        if not isinstance(fr, dict) or not isinstance(fr.get("id"), str) or not isinstance(fr.get("scene"), str):
            raise PlanError(f"{path}: frames[{k}] needs string 'id' and 'scene'")
        if "split" in fr and not isinstance(fr["split"], str):
            raise PlanError(f"{path}: frames[{k}].split must be a string")
        if fr["id"] in seen or "/" in fr["id"] or fr["id"].startswith("."):
            raise PlanError(f"{path}: frames[{k}].id {fr['id']!r} is duplicated or not a plain name")
        seen.add(fr["id"])
    return doc
