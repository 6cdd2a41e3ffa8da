"""Turn render passes into dataset files (layout: hoi_core/data/format.py, docs/dataset-format.md).

numpy + standard library only (PNG and PLY writers are here, EXR in exr.py), so it runs inside a
stock Blender. Frames are written into ``frames/.tmp-<id>/`` and renamed to ``frames/<id>/`` when
complete; only then a line is appended to ``index.jsonl`` (one ``os.write`` on an O_APPEND file, so
lines from parallel shards never interleave).
"""
from __future__ import annotations

import json
import os
import shutil
import struct
import zlib

import numpy as np

from hoi_core import atomic
from hoi_core.data import format as fmt
from hoi_core.data import raster
from render_jobs import exr


# ------------------------------------------------------------------------------------- encoders
def srgb_encode(linear: np.ndarray) -> np.ndarray:
    """Scene-linear [0, 1] → 8-bit sRGB (the 'Standard' view transform), rounded."""
    x = np.clip(np.asarray(linear, dtype=np.float64), 0.0, 1.0)
    s = np.where(x <= 0.0031308, 12.92 * x, 1.055 * np.power(x, 1.0 / 2.4) - 0.055)
    return np.clip(np.rint(s * 255.0), 0, 255).astype(np.uint8)


def _chunk(tag: bytes, data: bytes) -> bytes:
    return struct.pack(">I", len(data)) + tag + data + struct.pack(">I", zlib.crc32(tag + data) & 0xFFFFFFFF)


def write_png(path: str, img: np.ndarray, srgb: bool = False) -> None:
    """8-bit grey (H, W) or RGB (H, W, 3) PNG, written atomically."""
    a = np.asarray(img)
    if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
        raise ValueError(f"{path}: need uint8 (H,W) or (H,W,3), got {a.dtype} {a.shape}")
    h, w = a.shape[:2]
    ch = 1 if a.ndim == 2 else 3
    rows = a.reshape(h, w * ch)
    # filter 1 (Sub): byte minus the byte one pixel to the left
    sub = rows.astype(np.int16)
    sub[:, ch:] -= rows[:, :-ch]
    filtered = np.concatenate([np.ones((h, 1), np.uint8), (sub & 0xFF).astype(np.uint8)], axis=1)
    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0 if ch == 1 else 2, 0, 0, 0)
    parts = [b"\x89PNG\r\n\x1a\n", _chunk(b"IHDR", ihdr)]
    if srgb:
        parts.append(_chunk(b"sRGB", b"\x00"))
    parts += [_chunk(b"IDAT", zlib.compress(filtered.tobytes(), 6)), _chunk(b"IEND", b"")]
    _atomic_bytes(path, b"".join(parts))


def write_ply(path: str, vertices: np.ndarray, faces: np.ndarray) -> None:
    """Binary little-endian PLY (float x, y, z; uchar-counted int vertex_indices)."""
    v = np.ascontiguousarray(vertices, dtype="<f4")
    f = np.asarray(faces, dtype=np.int64)
    rec = np.empty(len(f), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    rec["n"] = 3
    rec["i"] = f
    header = ("ply\nformat binary_little_endian 1.0\ncomment hoi-toolkit world frame, metres\n"
              f"element vertex {len(v)}\nproperty float x\nproperty float y\nproperty float z\n"
              f"element face {len(f)}\nproperty list uchar int vertex_indices\nend_header\n")
    _atomic_bytes(path, header.encode("ascii") + v.tobytes() + rec.tobytes())


def _atomic_bytes(path: str, data: bytes) -> None:
    # a unique temporary per call (parallel shards may write the same shared file); no fsync: a frame
    # becomes visible only when its folder is renamed into place (commit_frame)
    atomic.write_bytes(path, data, fsync=False)


def write_json(path: str, obj) -> None:
    _atomic_bytes(path, (json.dumps(obj, indent=1, sort_keys=True, allow_nan=False) + "\n").encode("utf-8"))


#: one JSON line per append, atomic w.r.t. other appenders (hoi_core/atomic.py, standard library)
append_line = atomic.append_line


# ------------------------------------------------------------------------------------- per view
def transform(T, p) -> np.ndarray:
    T = np.asarray(T, dtype=np.float64)
    return np.asarray(p, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def project(K, cTw, points_w) -> tuple[np.ndarray, np.ndarray]:
    """Pixel coordinates (N,2) (pixel (u,v) covers [u,u+1); centre u+0.5) and camera z (N,)."""
    pc = transform(cTw, points_w)
    K = np.asarray(K, dtype=np.float64)
    z = pc[:, 2]
    uv = (pc @ K.T)[:, :2] / np.where(np.abs(z) < 1e-12, 1e-12, z)[:, None]
    return uv, z


def view_arrays(passes, camera: dict, instances: list[dict] | None = None) -> dict:
    """Dataset arrays of one view: rgb uint8, mask uint8 class labels, instance uint8 ids, depth
    float32 (0 background), normal float32 unit camera-frame (OpenCV) normals (0 background), and,
    when ``instances`` ([{"id", "name", "class", "vertices" (world), "faces"}]) is given, "amodal"
    {name: bool (H,W)} (not for the table) and "stats" (per-instance BOP statistics)."""
    rgb = srgb_encode(passes.rgb_linear)
    inst = passes.index.copy()
    hit = passes.depth < 1e9
    inst[~hit] = 0
    known = {0} | ({int(i["id"]) for i in instances} if instances is not None else set(range(256)))
    bad = np.setdiff1d(np.unique(inst), sorted(known))
    if len(bad):
        raise RuntimeError(f"object index pass has instance ids {bad.tolist()} that the scene does not have")
    mask = np.asarray(fmt.class_of_instance_lut(), np.uint8)[inst]
    valid = mask > 0
    depth = np.where(valid, passes.depth, fmt.DEPTH_BACKGROUND).astype(np.float32)
    R = np.asarray(camera["cTw"], dtype=np.float64)[:3, :3]
    n = passes.normal_world.astype(np.float64) @ R.T
    norm = np.linalg.norm(n, axis=-1)
    valid_n = valid & (norm > 1e-6)
    n = np.where(valid_n[..., None], n / np.maximum(norm, 1e-12)[..., None], 0.0).astype(np.float32)
    out = {"rgb": rgb, "mask": mask, "instance": inst, "depth": depth, "normal": n}
    if instances is not None:
        out["amodal"], out["stats"] = {}, []
        for it in instances:
            am = None
            if it["class"] != "table":
                am = raster.coverage(it["vertices"], it["faces"], camera["K"], camera["cTw"],
                                         camera["width"], camera["height"]) | (inst == it["id"])
                out["amodal"][it["name"]] = am
            out["stats"].append(raster.instance_stats(it["id"], inst, depth, am))
    return out


def camera_json(camera: dict) -> dict:
    return {"name": camera["name"], "width": int(camera["width"]), "height": int(camera["height"]),
            "K": [[float(x) for x in r] for r in camera["K"]],
            "cTw": [[float(x) for x in r] for r in camera["cTw"]]}


def write_view(vdir: str, arrays: dict, camera: dict) -> None:
    os.makedirs(vdir, exist_ok=True)
    write_png(os.path.join(vdir, fmt.RGB_PNG), arrays["rgb"], srgb=True)
    if "mask" in arrays:
        write_png(os.path.join(vdir, fmt.MASK_PNG), arrays["mask"])
        if "instance" in arrays:
            write_png(os.path.join(vdir, fmt.INSTANCE_PNG), arrays["instance"])
        if arrays.get("amodal"):
            os.makedirs(os.path.join(vdir, fmt.AMODAL_DIR), exist_ok=True)
            for name, am in arrays["amodal"].items():
                write_png(os.path.join(vdir, fmt.amodal_png(name)), np.where(am, 255, 0).astype(np.uint8))
        (dc,) = fmt.DEPTH_CHANNELS
        exr.write(os.path.join(vdir, fmt.DEPTH_EXR), {dc: arrays["depth"]})
        n = arrays["normal"]
        exr.write(os.path.join(vdir, fmt.NORMAL_EXR), {c: n[..., k] for k, c in enumerate(fmt.NORMAL_CHANNELS)})
    write_json(os.path.join(vdir, fmt.CAMERA_JSON), camera_json(camera))


# ------------------------------------------------------------------------------------- per frame
def instance_annotations(spec: dict) -> list[dict]:
    """annotations.json "instances": id, name, class, and category / object id / pose of each."""
    out = []
    for it in fmt.instance_table(len(spec["distractors"])):
        e = dict(it)
        if it["class"] == "object":
            e.update(category=spec["object"]["category"], object_id=spec["object"]["id"], wTo=spec["object"]["wTo"])
        elif it["class"] == "distractor":
            d = spec["distractors"][it["id"] - fmt.INSTANCE_DISTRACTOR0]
            e.update(category=d["category"], object_id=d["id"], wTo=d["wTo"])
        out.append(e)
    return out


def annotations(spec: dict, frame: dict, blender_version: str, view_stats: list | None = None) -> dict:
    """annotations.json of a frame; ``view_stats`` (one list of instance statistics per view, from
    :func:`view_arrays`) fills each view's "instances"."""
    h = spec["hand"]
    joints_h = np.asarray(h["joints_h"], dtype=np.float64)
    joints_w = transform(h["wTh"], joints_h)
    views = []
    for c in spec["cameras"]:
        uv, z = project(c["K"], c["cTw"], joints_w)
        inside = (z > 0) & (uv[:, 0] >= 0) & (uv[:, 0] < c["width"]) & (uv[:, 1] >= 0) & (uv[:, 1] < c["height"])
        views.append({"name": c["name"], "joints2d": uv.tolist(), "joints_z": z.tolist(),
                      "joints_in_image": inside.tolist()})
        if view_stats is not None:
            views[-1]["instances"] = view_stats[len(views) - 1]
    o = spec["object"]
    return {
        "format": "hoi-annotations", "version": fmt.VERSION,
        "id": frame["id"], "split": frame.get("split", "train"), "seed": spec["seed"],
        "hand": {k: h[k] for k in ("model", "side", "global_orient", "hand_pose", "betas", "transl", "wTh")}
        | {"joints3d_hand": joints_h.tolist(), "joints3d_world": joints_w.tolist()},
        "object": {"category": o["category"], "id": o["id"], "wTo": o["wTo"]},
        "distractors": [{"category": d["category"], "id": d["id"], "wTo": d["wTo"]} for d in spec["distractors"]],
        "instances": instance_annotations(spec),
        "views": views,
        "render": {"samples": spec["render"]["samples"], "denoise": spec["render"]["denoise"],
                   "seed": spec["render"]["seed"], "blender": blender_version},
    }


def frame_scene_json(spec: dict, spec_dir: str, fdir: str) -> dict:
    """The spec with mesh paths rewritten relative to the frame folder."""
    out = json.loads(json.dumps(spec))
    def rel(p):
        return os.path.relpath(os.path.join(spec_dir, p), fdir).replace(os.sep, "/")
    out["hand"]["mesh"] = rel(spec["hand"]["mesh"])
    out["object"]["mesh"] = rel(spec["object"]["mesh"])
    for d in out["distractors"]:
        d["mesh"] = rel(d["mesh"])
    return out


def write_frame_meta(tmp: str, final: str, spec: dict, spec_dir: str, frame: dict,
                     hand_mesh: dict, object_mesh: dict, blender_version: str, view_stats: list | None = None) -> None:
    os.makedirs(os.path.join(tmp, "meshes"), exist_ok=True)
    write_json(os.path.join(tmp, fmt.SCENE_JSON), frame_scene_json(spec, spec_dir, final))
    write_json(os.path.join(tmp, fmt.ANNOTATIONS_JSON), annotations(spec, frame, blender_version, view_stats))
    write_ply(os.path.join(tmp, fmt.HAND_PLY), transform(spec["hand"]["wTh"], hand_mesh["vertices"]),
              hand_mesh["faces"])
    write_ply(os.path.join(tmp, fmt.OBJECT_PLY), transform(spec["object"]["wTo"], object_mesh["vertices"]),
              object_mesh["faces"])


def commit_frame(tmp: str, final: str) -> None:
    """Move a complete temp frame folder into place (atomic rename on one file system)."""
    atomic.commit_dir(tmp, final, what="frame folder")


def remove_tree(path: str) -> None:
    shutil.rmtree(path, ignore_errors=True)
