"""Cameras with images in the scene -> a frame folder that ``hoi reconstruct`` reads.

The dataset layout (docs/dataset-format.md) is the only input ``hoi reconstruct`` knows, so the
scene is written out as one frame:

```
FRAME/scene.json          {"version": 1, "id", "hand": {"side", "wTh"}, "source": "blender-scene"}
FRAME/annotations.json    {"hand": {"wTh", "side"}}        (where the reconstruction reads wTh)
FRAME/views/NN/rgb.png    the camera's background image at the view's size (8-bit RGB)
FRAME/views/NN/camera.json {K, cTw, width, height, name}   (OpenCV, camera.camera_view)
```

- **Cameras**: the selected cameras that have a background image, else every visible camera
  with one. Cameras with the same intrinsics and pose (e.g. the cameras of an earlier
  reconstruction of the same views) count once. Views are numbered in camera-name order.
- **Image size**: the camera's ``hoi_resolution`` (imported cameras) or the render size. An image
  of another size is resampled when its aspect matches or the background is set to *Stretch*
  (what the viewport shows); otherwise the camera is refused with a message.
- **Wrist frame (wTh)**: the object chosen in the panel, else the active object, else the only
  ``wrist frame (wTh)`` empty in the scene: an empty (its world matrix, scale removed) or a hand
  armature (:func:`rig.wrist_frame`; a hand mesh stands for its armature).

Nothing here imports torch; pixels go through bpy and numpy only.
"""
from __future__ import annotations

import json
import os
import shutil

import bpy
import numpy as np

from . import camera, rig


class SceneFrameError(Exception):
    """The scene cannot be written as a frame (the message says what to change)."""


def _walk_objects(coll, seen=None):
    """Objects of ``coll`` and its children (an explicit walk: ``Collection.all_objects`` can
    hold freed objects right after an import in Blender 5.0.1)."""
    seen = set() if seen is None else seen
    if coll.name in seen:
        return
    seen.add(coll.name)
    yield from coll.objects
    for child in coll.children:
        yield from _walk_objects(child, seen)


def scene_objects(scene):
    out, names = [], set()
    for o in _walk_objects(scene.collection):
        if o.name not in names:
            names.add(o.name)
            out.append(o)
    return out


def background_image(cam_obj):
    """The first enabled background image of a camera (a ``bpy.types.Image``), or None."""
    if cam_obj.type != "CAMERA":
        return None
    for bg in cam_obj.data.background_images:
        if bg.source == "IMAGE" and bg.image is not None and getattr(bg, "show_background_image", True):
            return bg.image
    return None


def _background_method(cam_obj) -> str:
    for bg in cam_obj.data.background_images:
        if bg.source == "IMAGE" and bg.image is not None:
            return bg.frame_method
    return "STRETCH"


def scene_cameras(context) -> list:
    """The cameras to reconstruct from (see the module docstring), without duplicates."""
    vl = context.view_layer
    cams = [o for o in scene_objects(context.scene) if o.type == "CAMERA" and background_image(o) is not None]
    picked = [o for o in cams if o.select_get(view_layer=vl)]
    if not picked:
        picked = [o for o in cams if o.visible_get(view_layer=vl)]
    picked.sort(key=lambda o: o.name)
    out, keys = [], []
    for o in picked:
        K, cTw, w, h = camera.camera_view(o, context.scene)
        key = np.concatenate([K.ravel(), cTw.ravel(), [w, h]])
        if any(np.allclose(key, k, atol=1e-7) for k in keys):
            continue
        keys.append(key)
        out.append(o)
    return out


def _is_wrist(o) -> bool:
    return o is not None and (
        (o.type == "EMPTY" and o.get("hoi_part") == "wTh")
        or (o.type == "ARMATURE" and o.get(rig.ARMATURE_KEY) is not None))


def _side_near(o) -> str:
    """The hand side stored on ``o`` or on a hand in its collections (default right)."""
    if o.get("hoi_side") in ("right", "left"):
        return o["hoi_side"]
    for coll in o.users_collection:
        for other in coll.objects:
            if other.get("hoi_side") in ("right", "left"):
                return other["hoi_side"]
    return "right"


def wrist_source(context, chosen=None):
    """(object, wTh 4x4, side) for the reconstruction's hand frame."""
    obj = chosen
    if obj is None:
        act = context.view_layer.objects.active
        if act is not None and act.type == "MESH" and _is_wrist(act.parent):
            act = act.parent
        if _is_wrist(act):
            obj = act
    if obj is None:
        empties = [o for o in scene_objects(context.scene) if o.type == "EMPTY" and o.get("hoi_part") == "wTh"]
        if len(empties) == 1:
            obj = empties[0]
        elif len(empties) > 1:
            raise SceneFrameError(f"{len(empties)} wrist frames in the scene "
                                  f"({', '.join(sorted(o.name for o in empties))}): choose one as Wrist")
        else:
            raise SceneFrameError("no wrist frame: choose an empty placed at the wrist (x toward the middle "
                                  "finger, z out of the back of the hand) or a HOI hand armature as Wrist")
    if obj.type == "ARMATURE":
        try:
            wTh = rig.wrist_frame(obj)
        except ValueError as e:
            raise SceneFrameError(str(e)) from None
    elif obj.type == "EMPTY":
        wTh = camera.rigid(np.array(obj.matrix_world))
    else:
        raise SceneFrameError(f"Wrist {obj.name!r}: expected an empty or a hand armature, got a {obj.type.lower()}")
    return obj, wTh, _side_near(obj)


def _srgb(linear: np.ndarray) -> np.ndarray:
    a = np.clip(linear, 0.0, 1.0)
    return np.where(a <= 0.0031308, 12.92 * a, 1.055 * np.power(a, 1 / 2.4) - 0.055)


def _resample(px: np.ndarray, w: int, h: int) -> np.ndarray:
    """Bilinear resampling of (H, W, C) pixels to (h, w, C) (pixel centres at +0.5)."""
    H, W = px.shape[:2]
    ys = np.clip((np.arange(h) + 0.5) * H / h - 0.5, 0, H - 1)
    xs = np.clip((np.arange(w) + 0.5) * W / w - 0.5, 0, W - 1)
    y0, x0 = np.floor(ys).astype(int), np.floor(xs).astype(int)
    y1, x1 = np.minimum(y0 + 1, H - 1), np.minimum(x0 + 1, W - 1)
    fy, fx = (ys - y0)[:, None, None], (xs - x0)[None, :, None]
    top = px[y0][:, x0] * (1 - fx) + px[y0][:, x1] * fx
    bot = px[y1][:, x0] * (1 - fx) + px[y1][:, x1] * fx
    return top * (1 - fy) + bot * fy


def write_view_image(img, path: str, w: int, h: int, resample_ok: bool, where: str) -> None:
    """Write ``img`` as an 8-bit RGB PNG of size w x h at ``path``."""
    iw, ih = int(img.size[0]), int(img.size[1])
    if iw == 0 or ih == 0:
        raise SceneFrameError(f"{where}: background image {img.name!r} has no pixels (file missing?)")
    src = bpy.path.abspath(img.filepath_raw) if img.source == "FILE" and img.packed_file is None else ""
    if (iw, ih) == (w, h) and src.lower().endswith(".png") and os.path.isfile(src) and not img.is_float:
        shutil.copyfile(src, path)  # byte-exact
        return
    if (iw, ih) != (w, h) and not resample_ok:
        raise SceneFrameError(f"{where}: background image {img.name!r} is {iw}x{ih}, the camera's frame {w}x{h} "
                              "(other aspect): set the render size to the image's or the background to Stretch")
    px = np.empty(iw * ih * img.channels, dtype=np.float32)
    img.pixels.foreach_get(px)
    px = px.reshape(ih, iw, img.channels)  # bottom row first, as Blender stores it
    if img.channels == 1:
        px = np.repeat(px, 3, axis=2)
    rgb = px[..., :3]
    if img.is_float:
        rgb = _srgb(rgb)  # float images hold linear values; PNGs are sRGB
    if (iw, ih) != (w, h):
        rgb = _resample(rgb, w, h)
    out = bpy.data.images.new("hoi-view-tmp", w, h, alpha=True)
    try:
        rgba = np.concatenate([np.clip(rgb, 0, 1), np.ones((h, w, 1), np.float32)], axis=2)
        out.pixels.foreach_set(rgba.astype(np.float32).ravel())
        out.filepath_raw = path
        out.file_format = "PNG"
        out.save()
    finally:
        bpy.data.images.remove(out)


def write_frame(context, frame_dir: str, wrist=None, cameras=None, require_wrist: bool = True) -> dict:
    """Write the scene's cameras and wrist frame as a dataset frame into ``frame_dir`` (created;
    must not exist). Returns {"cameras": [names], "wrist": name, "side": side, "wTh": 4x4}.

    ``require_wrist=False`` (methods that estimate the wrist from the images): a scene without a wrist
    frame gives a frame of cameras and images only — no ``annotations.json``, ``scene.json`` with the
    hand side (right) alone; "wrist" and "wTh" are then None."""
    cams = scene_cameras(context) if cameras is None else list(cameras)
    if not cams:
        raise SceneFrameError("no camera with a background image in the scene (import a result, or add a "
                              "camera and give it the photo as its background image)")
    try:
        wobj, wTh, side = wrist_source(context, wrist)
    except SceneFrameError:
        if require_wrist:
            raise
        wobj, wTh, side = None, None, "right"
    os.makedirs(frame_dir)
    try:
        names = []
        for i, cam in enumerate(cams):
            K, cTw, w, h = camera.camera_view(cam, context.scene)
            img = background_image(cam)
            if img is None:
                raise SceneFrameError(f"camera {cam.name!r}: no background image")
            iw, ih = int(img.size[0]), int(img.size[1])
            same_aspect = ih > 0 and abs(iw / ih - w / h) <= 0.01 * (w / h)
            vdir = os.path.join(frame_dir, "views", f"{i:02d}")
            os.makedirs(vdir)
            write_view_image(img, os.path.join(vdir, "rgb.png"), w, h,
                             same_aspect or _background_method(cam) == "STRETCH", f"camera {cam.name!r}")
            with open(os.path.join(vdir, "camera.json"), "w", encoding="utf-8") as fh:
                json.dump({"K": K.tolist(), "cTw": cTw.tolist(), "width": w, "height": h, "name": cam.name}, fh)
            names.append(cam.name)
        fid = os.path.basename(os.path.normpath(frame_dir))
        hand = {"side": side}
        if wTh is not None:
            with open(os.path.join(frame_dir, "annotations.json"), "w", encoding="utf-8") as fh:
                json.dump({"hand": {"wTh": wTh.tolist(), "side": side}}, fh)
            hand["wTh"] = wTh.tolist()
        with open(os.path.join(frame_dir, "scene.json"), "w", encoding="utf-8") as fh:
            json.dump({"version": 1, "id": fid, "source": "blender-scene", "hand": hand}, fh)
    except BaseException:
        shutil.rmtree(frame_dir, ignore_errors=True)
        raise
    return {"cameras": names, "wrist": None if wobj is None else wobj.name, "side": side, "wTh": wTh}
