"""Exact per-pixel depth and label maps of triangle meshes by ray casting (embree through trimesh).

Conventions (project-wide, docs/dataset-format.md): OpenCV cameras (x right, y down, z forward),
``K`` in pixels, ``cTw`` world → camera, metres. Pixel (u, v) covers [u, u+1) × [v, v+1); its ray
goes through the pixel *centre* (u + 0.5, v + 0.5). Depth is the **planar camera z** of the first
hit (not the ray length), 0 where the ray hits nothing — the renderer's ``depth.exr`` convention.
Labels are the renderer's classes (0 background, 1 hand, 2 object, 3 distractor, 4 table); 0 where
nothing is hit.

How: one embree scene over the union of all meshes (world frame) answers "first triangle hit" for
every pixel ray (``trimesh.ray.ray_pyembree.RayMeshIntersector.intersects_first``, float32 inside
embree); the depth is then recomputed in float64 from the hit triangle's plane, so it is exact to
float64 for the triangle embree found. A :class:`Raycaster` builds the scene once and renders
any number of cameras; :func:`render_labels_depth` / :func:`render_depth` are one-view shortcuts.
"""
from __future__ import annotations

import numpy as np

from hoi_core.errors import InputError
from hoi_core.geometry.transforms import is_rigid


def _check_camera(K, cTw, width, height, name: str = "camera"):
    K = np.asarray(K, dtype=np.float64)
    T = np.asarray(cTw, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise InputError(f"{name}: K must be a finite 3x3 intrinsics matrix with fx, fy > 0, got {K.tolist()}")
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise InputError(f"{name}: cTw must be a finite 4x4 matrix, got shape {T.shape}")
    if not is_rigid(T):
        raise InputError(f"{name}: cTw is not a rigid transform (rotation part not orthonormal)")
    if int(width) != width or int(height) != height or width < 1 or height < 1:
        raise InputError(f"{name}: width/height must be positive integers, got {width}x{height}")
    return K, T, int(width), int(height)


def pixel_rays(K, cTw, width: int, height: int):
    """Ray origin (3,) (the camera centre, world) and directions (H*W, 3) (world, row-major over
    (v, u)) through pixel centres, scaled so that each direction has camera z = 1: the hit
    parameter along a direction is then the planar depth."""
    K, T, W, H = _check_camera(K, cTw, width, height)
    R, t = T[:3, :3], T[:3, 3]
    u = (np.arange(W) + 0.5 - K[0, 2]) / K[0, 0]
    v = (np.arange(H) + 0.5 - K[1, 2]) / K[1, 1]
    uu, vv = np.meshgrid(u, v)
    d_c = np.stack([uu.ravel(), vv.ravel(), np.ones(W * H)], axis=1)
    d_w = d_c @ R          # R^T d_c, row by row
    origin = -R.T @ t
    return origin, d_w


class Raycaster:
    """An embree scene over the union of labelled meshes (world frame); render it from any camera.

    ``meshes``: list of ``(vertices_w (N,3), faces (F,3), label int)``.
    """

    def __init__(self, meshes):
        import trimesh
        from trimesh.ray.ray_pyembree import RayMeshIntersector

        if not isinstance(meshes, (list, tuple)) or len(meshes) == 0:
            raise InputError("raycast: give at least one (vertices, faces, label) mesh")
        vs, fs, labs = [], [], []
        off = 0
        for n, m in enumerate(meshes):
            if len(m) != 3:
                raise InputError(f"raycast: mesh {n} must be (vertices, faces, label), got {len(m)} items")
            v = np.asarray(m[0], dtype=np.float64)
            f = np.asarray(m[1])
            lab = m[2]
            if v.ndim != 2 or v.shape[1] != 3 or not np.all(np.isfinite(v)):
                raise InputError(f"raycast: mesh {n}: vertices must be finite (N, 3), got {v.shape}")
            if f.ndim != 2 or f.shape[1] != 3 or not np.issubdtype(f.dtype, np.integer):
                raise InputError(f"raycast: mesh {n}: faces must be integer (F, 3), got {f.shape} {f.dtype}")
            if len(f) and (f.min() < 0 or f.max() >= len(v)):
                raise InputError(f"raycast: mesh {n}: face index out of range [0, {len(v)})")
            if int(lab) != lab or not 0 < int(lab) < 256:
                raise InputError(f"raycast: mesh {n}: label must be an integer in 1..255, got {lab!r}")
            if len(f) == 0:
                continue
            vs.append(v)
            fs.append(f.astype(np.int64) + off)
            labs.append(np.full(len(f), int(lab), dtype=np.uint8))
            off += len(v)
        if not fs:
            raise InputError("raycast: every mesh is empty")
        self.vertices = np.concatenate(vs)
        self.faces = np.concatenate(fs)
        self.face_label = np.concatenate(labs)
        a = self.vertices[self.faces[:, 0]]
        n = np.cross(self.vertices[self.faces[:, 1]] - a, self.vertices[self.faces[:, 2]] - a)
        self._n = n
        self._nd = np.einsum("ij,ij->i", n, a)   # plane: n . x = nd
        mesh = trimesh.Trimesh(self.vertices, self.faces, process=False, validate=False)
        self._rmi = RayMeshIntersector(mesh)

    def render(self, K, cTw, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
        """(labels (H,W) uint8, depth (H,W) float32 planar z in metres, 0 where nothing is hit).

        Only the pixels inside the bounding box of the projected vertices are cast (all of them when a
        vertex lies behind the camera)."""
        labels, depth, _ = self.render_hits(K, cTw, width, height)
        return labels, depth

    def render_hits(self, K, cTw, width: int, height: int, window=None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`render` plus the index (H,W) int64 of the triangle hit at each pixel (into
        ``self.faces``; -1 where nothing is hit), for shading. ``window`` = (u0, u1, v0, v1) pixels
        casts only the rays inside that box (outside it: nothing hit)."""
        K, T, W, H = _check_camera(K, cTw, width, height)
        labels = np.zeros((H, W), dtype=np.uint8)
        depth = np.zeros((H, W), dtype=np.float32)
        faces = np.full((H, W), -1, dtype=np.int64)
        pc = self.vertices @ T[:3, :3].T + T[:3, 3]
        if np.all(pc[:, 2] > 1e-9):
            u = K[0, 0] * pc[:, 0] / pc[:, 2] + K[0, 2]
            w = K[1, 1] * pc[:, 1] / pc[:, 2] + K[1, 2]
            u0, u1 = max(0, int(np.floor(u.min())) - 1), min(W, int(np.ceil(u.max())) + 1)
            v0, v1 = max(0, int(np.floor(w.min())) - 1), min(H, int(np.ceil(w.max())) + 1)
        else:
            u0, u1, v0, v1 = 0, W, 0, H
        if window is not None:
            u0, u1 = max(u0, int(window[0])), min(u1, int(window[1]))
            v0, v1 = max(v0, int(window[2])), min(v1, int(window[3]))
        if u0 >= u1 or v0 >= v1:
            return labels, depth, faces
        R, t = T[:3, :3], T[:3, 3]
        uu, vv = np.meshgrid((np.arange(u0, u1) + 0.5 - K[0, 2]) / K[0, 0],
                             (np.arange(v0, v1) + 0.5 - K[1, 2]) / K[1, 1])
        d_c = np.stack([uu.ravel(), vv.ravel(), np.ones(uu.size)], axis=1)
        d = d_c @ R          # R^T d_c row by row: world directions with camera z = 1
        origin = -R.T @ t
        tri = np.asarray(self._rmi.intersects_first(np.broadcast_to(origin, d.shape), d))
        hit = tri >= 0
        lab_box = np.zeros(len(d), dtype=np.uint8)
        dep_box = np.zeros(len(d), dtype=np.float32)
        tri_box = np.full(len(d), -1, dtype=np.int64)
        if hit.any():
            ti = tri[hit]
            n = self._n[ti]
            den = np.einsum("ij,ij->i", n, d[hit])
            with np.errstate(divide="ignore", invalid="ignore"):
                z = (self._nd[ti] - n @ origin) / den
            # a grazing hit (plane nearly parallel to the ray) has no usable plane depth: call it a
            # miss rather than return a huge value (embree's own float32 distance is not exposed)
            ok = np.isfinite(z) & (z > 0)
            idx = np.nonzero(hit)[0]
            lab_box[idx[ok]] = self.face_label[ti[ok]]
            dep_box[idx[ok]] = z[ok]
            tri_box[idx[ok]] = ti[ok]
        labels[v0:v1, u0:u1] = lab_box.reshape(v1 - v0, u1 - u0)
        depth[v0:v1, u0:u1] = dep_box.reshape(v1 - v0, u1 - u0)
        faces[v0:v1, u0:u1] = tri_box.reshape(v1 - v0, u1 - u0)
        return labels, depth, faces

    def occluded(self, origins, directions) -> np.ndarray:
        """(N,) bool: whether each ray (world origins (N,3), directions (N,3)) hits any triangle
        (shadow rays)."""
        return np.asarray(self._rmi.intersects_any(np.asarray(origins, np.float64),
                                                   np.asarray(directions, np.float64)), bool)

    def render_views(self, cameras) -> list[tuple[np.ndarray, np.ndarray]]:
        """[(labels, depth)] for a list of camera dicts with ``K``, ``cTw``, ``width``, ``height``."""
        return [self.render(c["K"], c["cTw"], c["width"], c["height"]) for c in cameras]


def render_labels_depth(meshes, K, cTw, width: int, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Label map (H,W) uint8 and planar depth (H,W) float32 of the union of ``meshes``
    (list of ``(vertices_w, faces, label)``) seen by one camera (see module doc)."""
    return Raycaster(meshes).render(K, cTw, width, height)


def render_depth(mesh, K, cTw, width: int, height: int) -> np.ndarray:
    """Planar depth (H,W) float32 of one mesh ``(vertices_w, faces)`` (0 where it is not hit)."""
    if not isinstance(mesh, (list, tuple)) or len(mesh) < 2:
        raise InputError("render_depth: mesh must be a (vertices, faces) pair")
    return Raycaster([(mesh[0], mesh[1], 1)]).render(K, cTw, width, height)[1]


def render_depth_views(mesh, cameras) -> list[np.ndarray]:
    """Planar depth maps of one mesh ``(vertices_w, faces)`` for several cameras (scene built once)."""
    if not isinstance(mesh, (list, tuple)) or len(mesh) < 2:
        raise InputError("render_depth_views: mesh must be a (vertices, faces) pair")
    rc = Raycaster([(mesh[0], mesh[1], 1)])
    return [rc.render(c["K"], c["cTw"], c["width"], c["height"])[1] for c in cameras]


def frame_meshes(frame_dir, distractors: bool = True, table: bool = True) -> list[tuple]:
    """Ground-truth labelled world-frame meshes of a rendered frame, for ray casting: the hand
    (``meshes/hand.ply``, label 1), the object (``meshes/object.ply``, 2), each distractor of
    ``scene.json`` (its mesh file in the object frame mapped by its ``wTo``, 3) and the table plane
    (``size`` at ``wTt``, 4). For training and evaluation only (inference never sees these)."""
    import os

    from hoi_core.data import format as fmt
    from hoi_core.data.frames import load_mesh, read_json

    frame_dir = os.fspath(frame_dir)
    out = []
    for part, lab in (("hand", 1), ("object", 2)):
        v, f = load_mesh(frame_dir, part)   # the layer's PLY reader; InputError naming a missing/bad file
        # the float32 vertices the ray caster has always used (the renderer writes float32 PLYs)
        out.append((v.astype(np.float32).astype(np.float64), f, lab))
    spec = read_json(os.path.join(frame_dir, fmt.SCENE_JSON), "the frame's SceneSpec", want_object=True)
    if distractors:
        for d in spec.get("distractors", []):
            p = os.path.join(frame_dir, d["mesh"])
            with np.load(p, allow_pickle=False) as z:
                v, f = np.asarray(z["vertices"], np.float64), np.asarray(z["faces"], np.int64)
            T = np.asarray(d["wTo"], np.float64)
            out.append((v @ T[:3, :3].T + T[:3, 3], f, 3))
    t = spec.get("table")
    if table and t is not None:
        hx, hy = float(t["size"][0]) / 2, float(t["size"][1]) / 2
        v = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], np.float64)
        T = np.asarray(t["wTt"], np.float64)
        out.append((v @ T[:3, :3].T + T[:3, 3], np.array([[0, 1, 2], [0, 2, 3]]), 4))
    return out
