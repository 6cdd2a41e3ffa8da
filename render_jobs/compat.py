"""Everything that depends on the Blender version (4.2 LTS … 5.0), and the camera convention change.

The rest of ``render_jobs`` calls these functions and never tests ``bpy.app.version`` itself.
Differences handled here:

- multilayer EXR output: 5.0 needs ``image_settings.media_type = "MULTI_LAYER_IMAGE"`` before
  ``file_format = "OPEN_EXR_MULTILAYER"`` is accepted; 4.2 has no ``media_type``.
- pass names in that EXR: 5.0 writes ``ViewLayer.Object Index.X`` (one part per pass), 4.2 writes
  ``ViewLayer.IndexOB.X`` (one part); depth is ``ViewLayer.Depth.Z`` in both.
- denoiser settings that only exist in newer versions (``denoising_quality``, ``denoising_use_gpu``).
- Cycles device selection (``--device auto|cpu|gpu``).
- pictures Blender cannot decode: ``bpy.data.images.load`` does not raise for a corrupt or
  truncated file, it makes a 0×0 image that Cycles renders magenta; :func:`load_image` raises.

:func:`opencv_to_blender_camera` is the one place where the OpenCV camera (x right, y down, z
forward, K in pixels, ``cTw``) becomes Blender's (looking down −z, y up, lens + sensor + shift);
it is pure numpy so it is tested without bpy as well as against ``world_to_camera_view``.
"""
from __future__ import annotations

import numpy as np

# OpenCV camera axes expressed in Blender camera axes (and back; it is its own inverse).
CV_TO_BLENDER_CAM = np.diag([1.0, -1.0, -1.0, 1.0])
SENSOR_WIDTH_MM = 36.0


def opencv_to_blender_camera(K, cTw, width: int, height: int) -> dict:
    """Blender camera settings that reproduce an OpenCV pinhole camera exactly.

    Returns ``matrix_world`` (4×4 numpy, Blender camera → world), ``lens`` (mm), ``sensor_width``
    (mm), ``sensor_fit`` ("HORIZONTAL"), ``shift_x``, ``shift_y``, ``pixel_aspect_x``,
    ``pixel_aspect_y``. Pixel (u, v) covers [u, u+1) × [v, v+1) in both conventions.
    """
    K = np.asarray(K, dtype=np.float64)
    cTw = np.asarray(cTw, dtype=np.float64)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (fx > 0 and fy > 0):
        raise ValueError(f"K must have positive focal lengths, got fx={fx}, fy={fy}")
    if abs(K[0, 1]) > 1e-9:
        raise ValueError("K with skew cannot be represented by a Blender camera")
    wTc = np.linalg.inv(cTw)
    matrix_world = wTc @ CV_TO_BLENDER_CAM
    ycor = fx / fy  # Blender: one pixel is ycor x-pixels tall, i.e. fy = fx / ycor
    if ycor >= 1.0:
        asp_x, asp_y = 1.0, ycor
    else:
        asp_x, asp_y = 1.0 / ycor, 1.0
    return {
        "matrix_world": matrix_world,
        "lens": fx * SENSOR_WIDTH_MM / width,
        "sensor_width": SENSOR_WIDTH_MM,
        "sensor_fit": "HORIZONTAL",
        "shift_x": (width / 2.0 - cx) / width,
        "shift_y": (cy - height / 2.0) * ycor / width,
        "pixel_aspect_x": asp_x,
        "pixel_aspect_y": asp_y,
    }


def blender_version() -> tuple[int, int, int]:
    import bpy

    return tuple(bpy.app.version)


def is_5x() -> bool:
    return blender_version() >= (5, 0, 0)


def reset_scene():
    """Empty factory state (drops every data-block: keeps memory flat across frames)."""
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    try:
        bpy.data.orphans_purge(do_recursive=True)
    except (AttributeError, TypeError, RuntimeError):
        pass
    return bpy.context.scene


def configure_multilayer_exr(image_settings, codec: str = "NONE") -> None:
    """Make the render result write a 32-bit multilayer EXR (NONE codec: fastest to write and read)."""
    if hasattr(image_settings, "media_type"):
        image_settings.media_type = "MULTI_LAYER_IMAGE"
    image_settings.file_format = "OPEN_EXR_MULTILAYER"
    image_settings.color_depth = "32"
    image_settings.exr_codec = codec


# EXR channel names of the passes for a render result written by configure_multilayer_exr.
def pass_channels(layer: str = "ViewLayer") -> dict[str, list[str]]:
    index = "Object Index" if is_5x() else "IndexOB"
    return {
        "rgb": [f"{layer}.Combined.{c}" for c in "RGBA"],
        "depth": [f"{layer}.Depth.Z"],
        "normal": [f"{layer}.Normal.{c}" for c in "XYZ"],
        "index": [f"{layer}.{index}.X"],
    }


def set_denoise(scene, enabled: bool, quality: str = "FAST", prefilter: str = "NONE") -> None:
    """OIDN denoising of the Combined pass. FAST/NONE halves the cost at 256² (reference/blender.md)."""
    cy = scene.cycles
    cy.use_denoising = bool(enabled)
    if not enabled:
        return
    cy.denoiser = "OPENIMAGEDENOISE"
    if hasattr(cy, "denoising_quality"):
        cy.denoising_quality = quality
    if hasattr(cy, "denoising_prefilter"):
        cy.denoising_prefilter = prefilter
    if hasattr(cy, "denoising_input_passes"):
        cy.denoising_input_passes = "RGB_ALBEDO_NORMAL"


_GPU_BACKENDS = ("OPTIX", "CUDA", "HIP", "ONEAPI", "METAL")
_detected: list = []  # [backend or None] once probed (factory resets forget the preferences)


def select_device(scene, device: str = "auto") -> str:
    """Set the Cycles device: "cpu", "gpu" (error if none) or "auto" (GPU when one is found).

    Returns the device actually used, e.g. "CPU" or "GPU:OPTIX".
    """
    import bpy

    device = device.lower()
    if device not in ("auto", "cpu", "gpu"):
        raise ValueError(f"--device must be auto, cpu or gpu, got {device!r}")
    scene.cycles.device = "CPU"
    if device == "cpu":
        return "CPU"
    try:
        prefs = bpy.context.preferences.addons["cycles"].preferences
    except (KeyError, AttributeError):
        prefs = None
    if prefs is not None:
        backends = _GPU_BACKENDS if not _detected else ([_detected[0]] if _detected[0] else [])
        for backend in backends:
            try:
                prefs.compute_device_type = backend
            except (TypeError, ValueError):
                continue
            try:
                prefs.refresh_devices()
            except AttributeError:
                prefs.get_devices()
            gpus = [d for d in prefs.devices if d.type == backend]
            if gpus:
                for d in prefs.devices:
                    d.use = d.type == backend
                scene.cycles.device = "GPU"
                if hasattr(scene.cycles, "denoising_use_gpu"):
                    scene.cycles.denoising_use_gpu = True
                _detected[:] = [backend]
                return f"GPU:{backend}"
        _detected[:] = [None]
        prefs.compute_device_type = "NONE"
    if device == "gpu":
        raise RuntimeError("--device gpu: Cycles found no GPU (OPTIX/CUDA/HIP/ONEAPI/METAL)")
    return "CPU"


def apply_camera(scene, cam_obj, K, cTw, width: int, height: int) -> None:
    """Put an OpenCV camera on a Blender camera object and the scene's render resolution."""
    import mathutils

    p = opencv_to_blender_camera(K, cTw, width, height)
    cam = cam_obj.data
    cam.type = "PERSP"
    cam.sensor_fit = p["sensor_fit"]
    cam.sensor_width = p["sensor_width"]
    cam.lens = p["lens"]
    cam.shift_x = p["shift_x"]
    cam.shift_y = p["shift_y"]
    cam_obj.matrix_world = mathutils.Matrix(p["matrix_world"].tolist())
    r = scene.render
    r.resolution_x = int(width)
    r.resolution_y = int(height)
    r.resolution_percentage = 100
    r.pixel_aspect_x = p["pixel_aspect_x"]
    r.pixel_aspect_y = p["pixel_aspect_y"]


class ImageLoadError(ValueError):
    """A picture file that Blender cannot decode (corrupt, truncated, empty or not an image)."""


def load_image(path: str, check_existing: bool = True):
    """``bpy.data.images.load(path)`` that raises :class:`ImageLoadError` when Blender cannot
    decode the file. Blender does not raise for a corrupt picture: it logs ``unknown file-format``
    (or a libpng error) and returns an image of size (0, 0) without pixels, which Cycles renders
    magenta. Reading ``size`` decodes the file (bpy 5.0.1, measured on random bytes, an empty file
    and truncated and bit-flipped PNGs: all (0, 0) with ``has_data`` false; a good PNG reports
    its size with ``has_data`` true). The failed image is removed again."""
    import bpy

    img = bpy.data.images.load(path, check_existing=check_existing)
    w, h = (int(x) for x in img.size)
    if w > 0 and h > 0 and img.has_data:
        return img
    try:
        bpy.data.images.remove(img)
    except (ReferenceError, RuntimeError):
        pass
    raise ImageLoadError(f"{path}: Blender cannot read this picture (corrupt, truncated or not an image; "
                         f"it would render magenta)")


def node_tree(idblock):
    """The shader node tree of a material or world (5.0 always has one; 4.2 needs use_nodes)."""
    if getattr(idblock, "node_tree", None) is None:
        idblock.use_nodes = True
    return idblock.node_tree


def set_sharp_edges(mesh, sharp) -> None:
    """Mark edges sharp (split normals there); ``sharp`` is a bool array over mesh.edges."""
    mesh.edges.foreach_set("use_edge_sharp", np.asarray(sharp, dtype=bool))
