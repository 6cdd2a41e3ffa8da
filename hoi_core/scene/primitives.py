"""Small standard-library geometry for SceneSpecs (usable inside Blender without numpy):
look-at camera poses, pinhole intrinsics, translations, an icosphere and a box, a default material,
and :func:`example_spec`, a small valid SceneSpec on disk for tests."""
from __future__ import annotations

import math
import os

from hoi_core.scene.npz import write_mesh_npz

def _det3(r) -> float:
    return (r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]))


def _sub(a, b):
    return [a[0] - b[0], a[1] - b[1], a[2] - b[2]]


def _cross(a, b):
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _unit(a):
    n = math.sqrt(sum(c * c for c in a))
    if n < 1e-12:
        raise ValueError("zero-length vector")
    return [c / n for c in a]


def look_at_cTw(eye, target, up=(0.0, 0.0, 1.0)) -> list[list[float]]:
    """OpenCV world->camera transform of a camera at ``eye`` looking at ``target`` (z forward,
    y down, x right; ``up`` is the world direction that appears up in the image)."""
    z = _unit(_sub(target, eye))
    x = _cross(z, list(up))
    if math.sqrt(sum(c * c for c in x)) < 1e-9:  # looking along up: pick another reference
        x = _cross(z, [0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0])
    x = _unit(x)
    y = _cross(z, x)
    R = [x, y, z]  # rows: camera axes in world coordinates
    t = [-sum(R[i][k] * eye[k] for k in range(3)) for i in range(3)]
    return [R[0] + [t[0]], R[1] + [t[1]], R[2] + [t[2]], [0.0, 0.0, 0.0, 1.0]]


def intrinsics(width: int, height: int, hfov_deg: float) -> list[list[float]]:
    """K for a pinhole with square pixels, the principal point at the image centre."""
    fx = 0.5 * width / math.tan(math.radians(hfov_deg) / 2.0)
    return [[fx, 0.0, width / 2.0], [0.0, fx, height / 2.0], [0.0, 0.0, 1.0]]


def translation(t) -> list[list[float]]:
    return [[1.0, 0.0, 0.0, float(t[0])], [0.0, 1.0, 0.0, float(t[1])],
            [0.0, 0.0, 1.0, float(t[2])], [0.0, 0.0, 0.0, 1.0]]


def icosphere(radius: float = 1.0, subdivisions: int = 2, center=(0.0, 0.0, 0.0), scale=(1.0, 1.0, 1.0)):
    """A watertight icosphere (vertices, faces), optionally scaled per axis (an ellipsoid)."""
    p = (1.0 + math.sqrt(5.0)) / 2.0
    verts = [_unit(v) for v in ([-1, p, 0], [1, p, 0], [-1, -p, 0], [1, -p, 0], [0, -1, p], [0, 1, p],
                                [0, -1, -p], [0, 1, -p], [p, 0, -1], [p, 0, 1], [-p, 0, -1], [-p, 0, 1])]
    faces = [[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
             [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
             [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]]
    for _ in range(subdivisions):
        cache: dict = {}

        def mid(a, b):
            key = (min(a, b), max(a, b))
            if key not in cache:
                verts.append(_unit([(verts[a][k] + verts[b][k]) / 2 for k in range(3)]))
                cache[key] = len(verts) - 1
            return cache[key]

        new = []
        for a, b, c in faces:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            new += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        faces = new
    v = [[center[k] + radius * scale[k] * q[k] for k in range(3)] for q in verts]
    return v, faces


def box(size=(1.0, 1.0, 1.0), center=(0.0, 0.0, 0.0)):
    """A watertight axis-aligned box (8 vertices, 12 outward-facing triangles)."""
    hx, hy, hz = (s / 2.0 for s in size)
    v = [[center[0] + sx * hx, center[1] + sy * hy, center[2] + sz * hz]
         for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)]
    f = [[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
         [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]]
    return v, f


def default_material(color=(0.5, 0.5, 0.5), roughness: float = 0.5, texture=None) -> dict:
    return {"base_color": [float(c) for c in color], "roughness": float(roughness),
            "metallic": 0.0, "texture": texture}


def example_spec(dirpath, n_cameras: int = 4, width: int = 64, height: int = 64,
                 with_table: bool = True, n_distractors: int = 1) -> dict:
    """Write a small valid SceneSpec (``scene.json``) and its meshes into ``dirpath``; return it.

    Plain geometry for unit tests of the spec and the renderer: the "hand" is an ellipsoid in
    the hand frame (palm side -z, extending along +x), the object a sphere with UVs touching
    the palm, a box distractor, a table at z = 0, cameras on a ring looking at the wrist region.
    Real plans use the hand model (hoi_core.scene.plan)."""
    from hoi_core.scene.spec import VERSION, save

    os.makedirs(dirpath, exist_ok=True)
    hv, hf = icosphere(1.0, 2, center=(0.08, 0.0, 0.0), scale=(0.09, 0.045, 0.02))
    write_mesh_npz(os.path.join(dirpath, "hand.npz"), hv, hf)
    ov, of = icosphere(0.035, 2)
    uv = [[0.5 + math.atan2(p[1], p[0]) / (2 * math.pi), 0.5 + math.asin(max(-1.0, min(1.0, p[2] / 0.035))) / math.pi]
          for p in ov]
    write_mesh_npz(os.path.join(dirpath, "object.npz"), ov, of, uv=uv)
    # hand frame: wrist at (0, 0, 0.12), palm facing down (-z of h = -z of w): wTh = translation
    wTh = translation((-0.06, 0.0, 0.12))
    # object centre under the palm: palm surface at hand z = -0.02 -> world z = 0.10
    wTo = translation((0.02, 0.0, 0.12 - 0.02 - 0.035))
    joints_h = [[0.0, 0.0, 0.0]] + [[0.03 + 0.035 * (j % 4), 0.04 - 0.02 * (j // 4), 0.0]
                                    for j in range(20)]
    distractors = []
    for i in range(n_distractors):
        name = f"distractor_{i:02d}.npz"
        bv, bf = box((0.05, 0.05, 0.08))
        write_mesh_npz(os.path.join(dirpath, name), bv, bf)
        distractors.append({"category": "box", "id": f"box-{i}", "mesh": name,
                            "wTo": translation((0.18, -0.15 + 0.1 * i, 0.04)),
                            "material": default_material((0.2, 0.3, 0.7))})
    target = [0.0, 0.0, 0.1]
    cams = []
    for i in range(n_cameras):
        a = 2 * math.pi * i / n_cameras
        eye = [0.6 * math.cos(a), 0.6 * math.sin(a), 0.45]
        cams.append({"name": f"cam{i:02d}", "width": width, "height": height,
                     "K": intrinsics(width, height, 50.0), "cTw": look_at_cTw(eye, target)})
    spec = {
        "version": VERSION, "id": "example", "seed": 0,
        "hand": {"model": "builtin", "side": "right", "global_orient": [0.0] * 3,
                 "hand_pose": [0.0] * 45, "betas": [0.0] * 10, "transl": [0.0] * 3,
                 "mesh": "hand.npz", "wTh": wTh, "joints_h": joints_h,
                 "material": default_material((0.8, 0.6, 0.5), 0.6)},
        "object": {"category": "ball", "id": "ball-0", "mesh": "object.npz", "wTo": wTo,
                   "material": default_material((0.8, 0.2, 0.1), 0.4,
                                                {"kind": "checker", "scale": 8.0,
                                                 "color2": [0.9, 0.9, 0.9]})},
        "distractors": distractors,
        "table": ({"wTt": translation((0.0, 0.0, 0.0)), "size": [1.0, 1.0],
                   "material": default_material((0.6, 0.5, 0.4), 0.8,
                                                {"kind": "image", "image": "skimage:brick",
                                                 "scale": 2.0, "color2": [0.0, 0.0, 0.0]})}
                  if with_table else None),
        "lights": [{"type": "AREA", "wTl": translation((0.0, 0.0, 1.5)), "energy": 60.0,
                    "color": [1.0, 1.0, 1.0], "size": 0.5},
                   {"type": "POINT", "wTl": translation((0.6, -0.6, 0.8)), "energy": 20.0,
                    "color": [1.0, 0.95, 0.9], "size": 0.05}],
        "world": {"color": [0.3, 0.3, 0.32], "strength": 0.5, "image": None},
        "cameras": cams,
        "render": {"samples": 8, "denoise": False, "seed": 0},
    }
    return save(spec, os.path.join(dirpath, "scene.json"))
