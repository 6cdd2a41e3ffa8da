"""Small planned jobs for the renderer tests, built with hoi_core.scene.spec and simple meshes,
plus ray-cast references (trimesh + embree) of what a camera should see."""
from __future__ import annotations

import json
import math
import os

import numpy as np

from hoi_core.scene import spec as S


def _mat(color, roughness=0.5, texture=None):
    return S.default_material(color, roughness, texture)


def make_spec(dirpath, frame_id="000000", width=128, height=128, n_views=2, samples=4, denoise=False,
              seed=0, shift=0.0, world_image=False, fx_scale=1.0):
    """A scene with an ellipsoid 'hand' (subdiv 3), a UV sphere object touching its palm, a box
    distractor and a textured table; cameras 0.42 m from the hand on a ring, looking down."""
    os.makedirs(dirpath, exist_ok=True)
    hv, hf = S.icosphere(1.0, 3, center=(0.08, 0.0, 0.0), scale=(0.09, 0.045, 0.022))
    S.write_mesh_npz(os.path.join(dirpath, "hand.npz"), hv, hf)
    r = 0.035
    ov, of = S.icosphere(r, 3)
    uv = [[0.5 + math.atan2(p[1], p[0]) / (2 * math.pi), 0.5 + math.asin(max(-1.0, min(1.0, p[2] / r))) / math.pi]
          for p in ov]
    S.write_mesh_npz(os.path.join(dirpath, "object.npz"), ov, of, uv=uv)
    bv, bf = S.box((0.05, 0.05, 0.08))
    S.write_mesh_npz(os.path.join(dirpath, "distractor_00.npz"), bv, bf)
    wTh = S.translation((-0.06 + shift, 0.0, 0.13))
    wTo = S.translation((0.02 + shift, 0.0, 0.13 - 0.022 - r))
    joints_h = [[0.0, 0.0, 0.0]] + [[0.03 + 0.03 * (j % 4), 0.03 - 0.015 * (j // 4), 0.0] for j in range(20)]
    target = [0.02 + shift, 0.0, 0.1]
    cams = []
    for i in range(n_views):
        a = 2 * math.pi * i / n_views + 0.3
        eye = [target[0] + 0.33 * math.cos(a), target[1] + 0.33 * math.sin(a), target[2] + 0.16]
        K = S.intrinsics(width, height, 50.0)
        K[0][0] *= fx_scale
        K[0][2] += 3.25  # an off-centre principal point exercises the camera shift
        K[1][2] -= 2.5
        cams.append({"name": f"cam{i:02d}", "width": width, "height": height, "K": K,
                     "cTw": S.look_at_cTw(eye, target)})
    spec = {
        "version": S.VERSION, "id": frame_id, "seed": seed,
        "hand": {"model": "builtin", "side": "right", "global_orient": [0.0] * 3,
                 "hand_pose": [0.0] * 45, "betas": [0.0] * 10, "transl": [0.0] * 3,
                 "mesh": "hand.npz", "wTh": wTh, "joints_h": joints_h,
                 "material": _mat((0.75, 0.55, 0.45), 0.6)},
        "object": {"category": "ball", "id": "ball-0", "mesh": "object.npz", "wTo": wTo,
                   "material": _mat((0.8, 0.2, 0.1), 0.4, {"kind": "checker", "scale": 8.0,
                                                             "color2": [0.9, 0.9, 0.9]})},
        "distractors": [{"category": "box", "id": "box-0", "mesh": "distractor_00.npz",
                         "wTo": S.translation((0.17 + shift, -0.12, 0.04)),
                         "material": _mat((0.2, 0.3, 0.7), 0.5, {"kind": "noise", "scale": 5.0,
                                                                  "color2": [0.1, 0.1, 0.3]})}],
        "table": {"wTt": S.translation((0.0, 0.0, 0.0)), "size": [1.2, 1.2],
                  "material": _mat((0.6, 0.5, 0.4), 0.8, {"kind": "image", "image": "skimage:brick",
                                                          "scale": 3.0, "color2": [0, 0, 0]})},
        "lights": [{"type": "AREA", "wTl": S.translation((0.0, 0.0, 1.2)), "energy": 40.0,
                    "color": [1.0, 1.0, 1.0], "size": 0.6},
                   {"type": "SUN", "wTl": S.translation((0.0, 0.0, 1.0)), "energy": 1.5,
                    "color": [1.0, 0.95, 0.9], "size": 0.1}],
        "world": {"color": [0.3, 0.3, 0.32], "strength": 0.5,
                  "image": "skimage:coffee" if world_image else None},
        "cameras": cams,
        "render": {"samples": samples, "denoise": denoise, "seed": seed},
    }
    return S.save(spec, os.path.join(dirpath, "scene.json"))


def write_job(root, n_frames=1, bad=(), **kw) -> list[dict]:
    """A planned folder (plan.json + plan/<id>/) of ``n_frames`` frames; ids in ``bad`` get a
    corrupt hand mesh so that their render fails."""
    frames = []
    for k in range(n_frames):
        fid = f"{k:06d}"
        d = os.path.join(root, "plan", fid)
        make_spec(d, frame_id=fid, seed=k, shift=0.01 * k, **kw)
        if fid in bad:
            with open(os.path.join(d, "hand.npz"), "wb") as f:
                f.write(b"not a zip file")
        frames.append({"id": fid, "split": "train" if k % 4 else "val", "scene": f"plan/{fid}/scene.json"})
    with open(os.path.join(root, "plan.json"), "w") as f:
        json.dump({"format": "hoi-plan", "version": 1, "frames": frames}, f)
    return frames


def world_meshes(spec, spec_dir):
    """[(label, trimesh.Trimesh in world frame, smooth)] for every object of the spec."""
    import trimesh

    def load(rel, T):
        z = np.load(os.path.join(spec_dir, rel))
        v = z["vertices"].astype(np.float64)
        T = np.asarray(T)
        return trimesh.Trimesh(v @ T[:3, :3].T + T[:3, 3], z["faces"], process=False)

    out = [(1, load(spec["hand"]["mesh"], spec["hand"]["wTh"]), True),
           (2, load(spec["object"]["mesh"], spec["object"]["wTo"]), True)]
    for d in spec["distractors"]:
        out.append((3, load(d["mesh"], d["wTo"]), False))
    if spec["table"] is not None:
        sx, sy = spec["table"]["size"]
        T = np.asarray(spec["table"]["wTt"])
        v = np.array([[-sx / 2, -sy / 2, 0], [sx / 2, -sy / 2, 0], [sx / 2, sy / 2, 0], [-sx / 2, sy / 2, 0]])
        out.append((4, trimesh.Trimesh(v @ T[:3, :3].T + T[:3, 3], [[0, 1, 2], [0, 2, 3]], process=False), False))
    return out


def pixel_rays(cam):
    """World-frame origins and unit directions of rays through every pixel centre (row-major)."""
    K, cTw = np.asarray(cam["K"]), np.asarray(cam["cTw"])
    W, H = cam["width"], cam["height"]
    u, v = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    pix = np.stack([u.ravel(), v.ravel(), np.ones(u.size)], 1)
    d_c = pix @ np.linalg.inv(K).T
    R, t = cTw[:3, :3], cTw[:3, 3]
    d_w = d_c @ R  # R^T d
    d_w /= np.linalg.norm(d_w, axis=1, keepdims=True)
    origin = -R.T @ t
    return np.broadcast_to(origin, d_w.shape).copy(), d_w, d_c


def raycast(spec, spec_dir, cam):
    """Reference label (H,W), camera z (H,W; 0 none) and camera-frame unit normal (H,W,3) of the
    first surface hit through each pixel centre."""
    import trimesh

    meshes = world_meshes(spec, spec_dir)
    allv, allf, lab, smooth_face, vn = [], [], [], [], []
    off = 0
    for label, m, smooth in meshes:
        allv.append(m.vertices)
        allf.append(m.faces + off)
        lab.append(np.full(len(m.faces), label))
        smooth_face.append(np.full(len(m.faces), smooth))
        vn.append(m.vertex_normals)
        off += len(m.vertices)
    scene = trimesh.Trimesh(np.concatenate(allv), np.concatenate(allf), process=False)
    lab, smooth_face, vn = np.concatenate(lab), np.concatenate(smooth_face), np.concatenate(vn)
    o, d, d_c = pixel_rays(cam)
    locs, ray_idx, tri = scene.ray.intersects_location(o, d, multiple_hits=False)
    H, W = cam["height"], cam["width"]
    label = np.zeros(H * W, np.uint8)
    depth = np.zeros(H * W)
    normal = np.zeros((H * W, 3))
    cTw = np.asarray(cam["cTw"])
    R, t = cTw[:3, :3], cTw[:3, 3]
    label[ray_idx] = lab[tri]
    pc = locs @ R.T + t
    depth[ray_idx] = pc[:, 2]
    fn = scene.face_normals[tri]
    bary = trimesh.triangles.points_to_barycentric(scene.triangles[tri], locs)
    sn = np.einsum("ij,ijk->ik", bary, vn[scene.faces[tri]])
    sn /= np.linalg.norm(sn, axis=1, keepdims=True)
    n = np.where(smooth_face[tri][:, None], sn, fn)
    n = np.where((np.einsum("ij,ij->i", n, d[ray_idx]) > 0)[:, None], -n, n)  # face the camera
    normal[ray_idx] = n @ R.T
    return label.reshape(H, W), depth.reshape(H, W), normal.reshape(H, W, 3)
