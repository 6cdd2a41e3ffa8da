"""The on-disk dataset layout, version 2 (version 1 is still read), in one place
(docs/dataset-format.md explains it).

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
          mask.png            uint8 class labels (LABELS), H x W
          instance.png        uint8 instance ids (version 2): 0 nothing, 1 hand, 2 held object,
                              3 table, 4 + k distractor k (annotations.json "instances")
          amodal/<name>.png   uint8 0/255 amodal (unoccluded) mask of instance <name> (version 2):
                              hand, object, distractor_00, ... (not the table)
          depth.exr           float32 camera-frame z in metres; DEPTH_BACKGROUND where nothing was
                              hit. Channel "Y" (version 2: OpenCV and Blender read it as grey);
                              "Z" in version 1
          normal.exr          float32 unit normals in the OpenCV camera frame (facing the camera:
                              z < 0 for visible surfaces); 0 background. Channels "R","G","B"
                              (version 2) or "X","Y","Z" (version 1)
          camera.json         {"K", "cTw", "width", "height", "name"}
      frames/.tmp-000000/     a frame being written (never read; removed on restart)
"""
from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import NamedTuple

from hoi_core.errors import InputError

log = logging.getLogger("hoi.data")

FORMAT = "hoi-dataset"
VERSION = 2                 # what the renderer writes
READ_VERSIONS = (1, 2)      # what the readers accept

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
MESH_FILES = (HAND_PLY, OBJECT_PLY)
FRAME_FILES = (SCENE_JSON, ANNOTATIONS_JSON) + MESH_FILES

RGB_PNG = "rgb.png"
MASK_PNG = "mask.png"
DEPTH_EXR = "depth.exr"
NORMAL_EXR = "normal.exr"
CAMERA_JSON = "camera.json"
INSTANCE_PNG = "instance.png"
AMODAL_DIR = "amodal"
VIEW_FILES_V1 = (RGB_PNG, MASK_PNG, DEPTH_EXR, NORMAL_EXR, CAMERA_JSON)
VIEW_FILES = VIEW_FILES_V1 + (INSTANCE_PNG,)
# EXR channel names by version: version 2 uses names that OpenCV, Blender and image viewers map
# to grey / colour (a single "Z" reads as zeros in OpenCV; "X,Y,Z" as one channel)
DEPTH_CHANNELS = ("Y",)
NORMAL_CHANNELS = ("R", "G", "B")
DEPTH_CHANNELS_V1 = ("Z",)
NORMAL_CHANNELS_V1 = ("X", "Y", "Z")

# instance ids of instance.png (version 2)
INSTANCE_HAND, INSTANCE_OBJECT, INSTANCE_TABLE, INSTANCE_DISTRACTOR0 = 1, 2, 3, 4
MAX_DISTRACTORS = 255 - INSTANCE_DISTRACTOR0 + 1   # uint8 ids


def view_files(version: int) -> tuple:
    """The files every view folder of a dataset of ``version`` has."""
    return VIEW_FILES if int(version) >= 2 else VIEW_FILES_V1


def instance_table(n_distractors: int) -> list[dict]:
    """The instances of a frame with ``n_distractors`` distractors: [{"id", "name", "class"}] with
    ``class`` a LABELS name. The one place that numbers instances (renderer, checker, exports)."""
    n = int(n_distractors)
    if not 0 <= n <= MAX_DISTRACTORS:
        raise ValueError(f"{n} distractors: instance ids are uint8, at most {MAX_DISTRACTORS} distractors")
    out = [{"id": INSTANCE_HAND, "name": "hand", "class": "hand"},
           {"id": INSTANCE_OBJECT, "name": "object", "class": "object"},
           {"id": INSTANCE_TABLE, "name": "table", "class": "table"}]
    out += [{"id": INSTANCE_DISTRACTOR0 + k, "name": f"distractor_{k:02d}", "class": "distractor"}
            for k in range(n)]
    return out


def class_of_instance_lut() -> "list[int]":
    """256-entry list: class label (LABELS) of each instance id of instance.png."""
    lut = [LABELS["distractor"]] * 256
    lut[0] = LABELS["background"]
    lut[INSTANCE_HAND] = LABELS["hand"]
    lut[INSTANCE_OBJECT] = LABELS["object"]
    lut[INSTANCE_TABLE] = LABELS["table"]
    return lut


def amodal_png(name: str) -> str:
    """Path of instance ``name``'s amodal mask inside a view folder."""
    return f"{AMODAL_DIR}/{name}.png"


def dataset_info() -> dict:
    """The content of DIR/dataset.json."""
    return {
        "format": FORMAT,
        "version": VERSION,
        "labels": dict(LABELS),
        "instances": {"hand": INSTANCE_HAND, "object": INSTANCE_OBJECT, "table": INSTANCE_TABLE,
                      "distractor_first": INSTANCE_DISTRACTOR0},
        "depth": {"unit": "m", "kind": "camera-z", "background": DEPTH_BACKGROUND,
                  "channels": list(DEPTH_CHANNELS)},
        "normal": {"frame": "camera-opencv", "background": list(NORMAL_BACKGROUND),
                   "channels": list(NORMAL_CHANNELS)},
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


class IndexIssue(NamedTuple):
    """A line of ``index.jsonl`` that readers skip: ``code`` is ``bad-index`` (not a JSON object
    with a plain string "id") or ``duplicate-frame`` (an id already listed); ``line`` counts from 1."""

    line: int
    code: str
    message: str


def is_plain_id(x) -> bool:
    """A frame id usable as a folder name: a non-empty string without ``/`` or ``\\`` that does not
    start with ``.``."""
    return isinstance(x, str) and bool(x) and "/" not in x and "\\" not in x and not x.startswith(".")


_plain_id = is_plain_id


def parse_index(path) -> tuple[list[dict], list[IndexIssue]]:
    """The entries of an ``index.jsonl`` (first line of each id, in file order) and the lines skipped.

    The one rule for every reader of the index (``hoi_core.data.reader``, ``hoi dataset check``, the
    trainers, the renderer's resume): a line is used when it is a JSON object whose ``"id"`` is a
    plain folder name (a non-empty string without ``/`` that does not start with ``.``) and whose
    ``"split"``, when present, is a string. Any other line (a torn last line after a crash or a full
    disk, ``[1, 2]``, ``{"split": "train"}``, bytes that are not UTF-8) is skipped and returned as an
    :class:`IndexIssue`; so is a repeated id. Blank lines are ignored. Raises ``InputError`` only when
    the file cannot be read at all.
    """
    try:
        with open(path, "rb") as f:
            data = f.read()
    except OSError as e:
        raise InputError(f"{path}: cannot read ({e.strerror or e})") from None
    entries, issues, seen = [], [], {}
    for n, raw in enumerate(data.split(b"\n"), 1):
        if not raw.strip():
            continue
        try:
            e = json.loads(raw.decode("utf-8"))
        except UnicodeDecodeError:
            issues.append(IndexIssue(n, "bad-index", "not UTF-8 text"))
            continue
        except ValueError as err:
            issues.append(IndexIssue(n, "bad-index", f"not JSON ({err})"))
            continue
        except RecursionError:
            issues.append(IndexIssue(n, "bad-index", "not an index line (JSON nested too deeply)"))
            continue
        if not isinstance(e, dict):
            issues.append(IndexIssue(n, "bad-index", f"a JSON {type(e).__name__}, not an object with an \"id\""))
            continue
        if not _plain_id(e.get("id")):
            what = "no \"id\"" if "id" not in e else f"id {e['id']!r} is not a plain folder name"
            issues.append(IndexIssue(n, "bad-index", what))
            continue
        if "split" in e and not isinstance(e["split"], str):
            issues.append(IndexIssue(n, "bad-index", f"split {e['split']!r} is not a string"))
            continue
        if e["id"] in seen:
            issues.append(IndexIssue(n, "duplicate-frame", f"frame {e['id']} listed again (first on line {seen[e['id']]})"))
            continue
        seen[e["id"]] = n
        entries.append(e)
    return entries, issues


def read_index(path) -> list[dict]:
    """:func:`parse_index`'s entries; each skipped line is logged as a warning naming the file and line
    (logger ``hoi.data``), so one bad line never stops a reader."""
    entries, issues = parse_index(path)
    for it in issues:
        log.warning("%s: line %d: %s; line skipped", path, it.line, it.message)
    return entries


def entry_split(entry: dict) -> str:
    """The split of an index entry (``"train"`` when the line has none, as the renderer writes)."""
    return entry.get("split", "train")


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
    except (OSError, ValueError) as e:   # ValueError: JSONDecodeError, UnicodeDecodeError
        raise PlanError(f"{path}: cannot read: {e}") from None
    except RecursionError:
        raise PlanError(f"{path}: cannot read: JSON nested too deeply") from None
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


def read_json(path, what: str = "", *, error: type = InputError, want_object: bool = False):
    """The one reader of a JSON file a user can hand us (a dataset's, a bank's or a job's file, a
    ``--cameras`` list, a folder's cached ``dataset.json``): the parsed value.

    A missing file, one that cannot be read, bytes that are not UTF-8, text that is not JSON, JSON
    nested too deeply for Python (and, with ``want_object``, a value that is not a JSON object) raise
    ``error(message)``, the message naming the file (``what`` says what the file is for): never a
    traceback. ``error`` is the caller's one-argument error class (InputError by default: the CLI
    prints it and exits 2; the renderer passes its own). Standard library only (vendored).
    """
    path = Path(path)
    if not path.is_file():
        raise error(f"{path}: missing ({what})" if what else f"{path}: missing")
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as e:
        raise error(f"{path}: not valid JSON ({e})") from None
    except OSError as e:
        raise error(f"{path}: cannot read ({e.strerror or e})") from None
    except RecursionError:
        raise error(f"{path}: not valid JSON (nested too deeply)") from None
    if want_object and not isinstance(doc, dict):
        raise error(f"{path}: a JSON {type(doc).__name__}, not an object")
    return doc


def check_version(info: dict, where: str) -> int:
    """The version of a dataset.json / annotations.json ``info`` this reader knows, or InputError."""
    v = info.get("version") if isinstance(info, dict) else None
    if v not in READ_VERSIONS:
        raise InputError(f"{where}: format {info.get('format') if isinstance(info, dict) else None!r} "
                         f"version {v!r}; this reader knows {FORMAT} {', '.join(map(str, READ_VERSIONS))}")
    return int(v)
