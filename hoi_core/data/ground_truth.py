"""A rendered dataset frame's ground truth as a Result (``hoi result from-frame``, the add-on's frame
import, ``hoi demo``'s ground-truth folder).

Reads through the dataset access layer (:mod:`hoi_core.data.frames`): ``wTh`` under its rule
(``annotations.json``, else ``scene.json``), the rest of the hand (parameters, ``joints_h``, side,
material) and the object from ``scene.json`` (the SceneSpec), ``meshes/hand.ply`` and
``meshes/object.ply`` (world frame) through the one PLY reader, and every ``views/NN/camera.json``
with its ``rgb.png``. The Result format itself is :mod:`hoi_core.result`. Standard library + numpy
(the Blender extension vendors it, through ``hoi_core.result.from_frame``).
"""
from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from hoi_core import result as R
from hoi_core.data import format as fmt
from hoi_core.data.frames import frame_hand_entry, frame_side, mesh_path, read_json
from hoi_core.errors import InputError


def from_frame(frame_dir) -> R.Result:
    """The ground truth of a rendered dataset frame (``DIR/frames/000000``) as a :class:`~hoi_core.result.Result`.

    Raises :class:`InputError` naming the file."""
    t0 = time.perf_counter()
    frame = Path(frame_dir)
    if not frame.is_dir():
        raise InputError(f"FRAME_DIR {frame}: not a folder")
    spath = frame / fmt.SCENE_JSON
    scene = read_json(spath, "the frame's SceneSpec")
    if not isinstance(scene, dict) or not isinstance(scene.get("hand"), dict):
        raise InputError(f"{spath}: no 'hand' entry (not a SceneSpec)")
    hand = scene["hand"]
    wpath, whand = frame_hand_entry(frame)
    try:
        wTh = R._rigid(whand.get("wTh"), "hand.wTh")
    except R.ResultError as e:
        raise InputError(f"{wpath}: {e}") from None
    try:
        joints_h = R._finite_array(hand.get("joints_h"), (R.N_KEYPOINTS, 3), "hand.joints_h")
    except R.ResultError as e:
        raise InputError(f"{spath}: {e}") from None
    hTw = np.linalg.inv(wTh)
    meshes = {}
    for part in ("hand", "object"):
        p = mesh_path(frame, part)
        if not p.is_file():
            raise InputError(f"{p}: missing (the frame's {part} mesh, world frame)")
        meshes[part] = R.read_ply(p).transformed(hTw)
    params = None
    if all(k in hand for k in R.PARAM_SIZES):
        params = {"model": hand.get("model", "builtin"), **{k: hand[k] for k in R.PARAM_SIZES}}
    obj = scene.get("object") or {}
    if not isinstance(obj, dict):
        raise InputError(f"{spath}: object: expected an object, got {type(obj).__name__}")
    views = []
    vdir = frame / "views"
    for d in sorted(vdir.iterdir()) if vdir.is_dir() else []:
        if not d.is_dir():
            continue
        cpath = d / fmt.CAMERA_JSON
        cam = read_json(cpath, "the view's camera")
        if not isinstance(cam, dict):
            raise InputError(f"{cpath}: expected a JSON object with K, cTw, width, height")
        try:
            K = R._intrinsics(cam.get("K"), "K")
            cTw = R._rigid(cam.get("cTw"), "cTw")
        except R.ResultError as e:
            raise InputError(f"{cpath}: {e}") from None
        size = []
        for key in ("width", "height"):
            if key not in cam:
                raise InputError(f"{cpath}: {key}: missing (the image size in pixels)")
            x = cam[key]
            if (isinstance(x, bool) or not isinstance(x, (int, float)) or not np.isfinite(x)
                    or x != int(x) or x < 1):
                raise InputError(f"{cpath}: {key}: expected a positive integer (pixels), got {x!r}")
            size.append(int(x))
        image = d / fmt.RGB_PNG
        views.append(R.View(d.name, size[0], size[1], K, cTw, image if image.is_file() else None))
    if not views:
        raise InputError(f"{vdir}: no views (expected views/00/camera.json, ...)")
    wTo = obj.get("wTo")
    return R.validate(R.Result(
        wTh=wTh, hand=meshes["hand"], object=meshes["object"], id=str(scene.get("id", frame.name)),
        side=frame_side(frame), hand_params=params,
        joints_w=joints_h @ wTh[:3, :3].T + wTh[:3, 3],
        hand_material=R._check_material(hand.get("material"), "hand.material"),
        object_material=R._check_material(obj.get("material"), "object.material"),
        object_category=obj.get("category"), object_id=obj.get("id"),
        wTo=None if wTo is None else R._rigid(wTo, "object.wTo"),
        views=views,
        source={"kind": "ground-truth", "frame_dir": str(frame.resolve())},
        timings={"from_frame_s": round(time.perf_counter() - t0, 4)},
    ))
