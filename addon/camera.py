"""OpenCV <-> Blender cameras: the one place the add-on converts camera conventions.

OpenCV (all project data): x right, y down, z forward; K = [[fx,0,cx],[0,fy,cy],[0,0,1]] in pixels
with the origin at the top-left image corner (pixel (u, v) covers [u, u+1) x [v, v+1)); ``cTw``
maps world points into the camera. Blender: the camera looks down its local -z with +y up;
intrinsics are a focal length in mm over a sensor width, a shift in units of the image width
(sensor fit HORIZONTAL) and a pixel aspect ratio for fx != fy.

OpenCV -> Blender is the renderer's own conversion, ``render_jobs.compat.opencv_to_blender_camera``
(vendored with the extension; it refuses skew and non-positive focal lengths), so the add-on and
the renderer place a camera the same way; this module adds its inverse and the bpy side.
"""
from __future__ import annotations

import numpy as np

from . import core

_compat = core.compat()
SENSOR_WIDTH_MM = _compat.SENSOR_WIDTH_MM
#: OpenCV camera axes expressed in Blender camera axes (and back): flip y and z
CV_TO_BL = _compat.CV_TO_BLENDER_CAM


def opencv_to_blender(K, cTw, width: int, height: int) -> dict:
    """Blender camera settings reproducing an OpenCV camera: ``render_jobs.compat``'s
    ``opencv_to_blender_camera`` (``matrix_world``, ``lens``, ``sensor_width``, ``sensor_fit``,
    ``shift_x``, ``shift_y``, ``pixel_aspect_x``, ``pixel_aspect_y``; ValueError for a K with skew
    or a focal length <= 0) plus the render size ``resolution_x``, ``resolution_y``.
    """
    p = dict(_compat.opencv_to_blender_camera(K, cTw, width, height))
    p["resolution_x"], p["resolution_y"] = int(width), int(height)
    return p


def blender_to_opencv(matrix_world, lens: float, sensor_width: float, sensor_fit: str,
                      shift_x: float, shift_y: float, width: int, height: int,
                      pixel_aspect_x: float = 1.0, pixel_aspect_y: float = 1.0,
                      sensor_height: float | None = None):
    """The inverse of :func:`opencv_to_blender`: (K 3x3, cTw 4x4) of a Blender camera.

    ``sensor_fit`` "AUTO" is resolved as Blender does (the larger pixel extent of the image, with
    the sensor width); "VERTICAL" uses ``sensor_height``.
    """
    ycor = pixel_aspect_y / pixel_aspect_x
    fit = sensor_fit
    if fit == "AUTO":
        fit = "HORIZONTAL" if width >= height * ycor else "VERTICAL"
    viewfac = width if fit == "HORIZONTAL" else ycor * height
    sensor = sensor_width
    if sensor_fit == "VERTICAL":
        sensor = sensor_height if sensor_height is not None else sensor_width
    fx = lens / sensor * viewfac
    fy = fx / ycor
    cx = 0.5 * width - shift_x * viewfac
    cy = 0.5 * height + shift_y * viewfac / ycor
    K = np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]])
    wTc = np.asarray(matrix_world, dtype=np.float64) @ CV_TO_BL
    return K, np.linalg.inv(wTc)


def apply_to_camera(cam_obj, scene, K, cTw, width: int, height: int, set_resolution: bool = True):
    """Set a Blender camera object (and, optionally, the scene's render size) from OpenCV data."""
    import mathutils

    p = opencv_to_blender(K, cTw, width, height)
    data = cam_obj.data
    data.type = "PERSP"
    data.sensor_fit = p["sensor_fit"]
    data.sensor_width = p["sensor_width"]
    data.lens = p["lens"]
    data.shift_x = p["shift_x"]
    data.shift_y = p["shift_y"]
    cam_obj.matrix_world = mathutils.Matrix(p["matrix_world"].tolist())
    cam_obj["hoi_resolution"] = [int(width), int(height)]
    cam_obj["hoi_pixel_aspect"] = [p["pixel_aspect_x"], p["pixel_aspect_y"]]
    if set_resolution:
        r = scene.render
        r.resolution_x, r.resolution_y, r.resolution_percentage = int(width), int(height), 100
        r.pixel_aspect_x, r.pixel_aspect_y = p["pixel_aspect_x"], p["pixel_aspect_y"]
    return p


def camera_to_opencv(cam_obj, scene):
    """(K, cTw, width, height) of a Blender camera object at the scene's render resolution."""
    r = scene.render
    w = int(round(r.resolution_x * r.resolution_percentage / 100))
    h = int(round(r.resolution_y * r.resolution_percentage / 100))
    d = cam_obj.data
    K, cTw = blender_to_opencv(np.array(cam_obj.matrix_world), d.lens, d.sensor_width, d.sensor_fit,
                               d.shift_x, d.shift_y, w, h, r.pixel_aspect_x, r.pixel_aspect_y,
                               sensor_height=d.sensor_height)
    return K, cTw, w, h


def rigid(matrix) -> np.ndarray:
    """The rigid part (rotation and translation, scale removed) of a 4x4 object matrix."""
    M = np.asarray(matrix, dtype=np.float64)
    U, _, Vt = np.linalg.svd(M[:3, :3])
    R = U @ Vt
    if np.linalg.det(R) < 0:  # a mirrored object: keep a proper rotation
        U[:, -1] *= -1
        R = U @ Vt
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R, M[:3, 3]
    return out


def camera_view(cam_obj, scene):
    """(K, cTw, width, height) of one camera as the project stores a view.

    The image size is the camera's own ``hoi_resolution`` (set when a result was imported; every
    imported camera keeps its view's size and pixel aspect) or else the scene's render size; the
    object's scale is ignored (a scaled camera still projects like an unscaled one).
    """
    r = scene.render
    res = cam_obj.get("hoi_resolution")
    if res is not None and len(res) == 2:
        w, h = int(res[0]), int(res[1])
    else:
        w = int(round(r.resolution_x * r.resolution_percentage / 100))
        h = int(round(r.resolution_y * r.resolution_percentage / 100))
    asp = cam_obj.get("hoi_pixel_aspect")
    ax, ay = (float(asp[0]), float(asp[1])) if asp is not None and len(asp) == 2 else (r.pixel_aspect_x, r.pixel_aspect_y)
    d = cam_obj.data
    K, cTw = blender_to_opencv(rigid(cam_obj.matrix_world), d.lens, d.sensor_width, d.sensor_fit,
                               d.shift_x, d.shift_y, w, h, ax, ay, sensor_height=d.sensor_height)
    return K, cTw, w, h
