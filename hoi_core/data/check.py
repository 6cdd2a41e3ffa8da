"""Validate a rendered dataset (``hoi dataset check DIR``): every problem is a named :class:`Problem`.

Codes (stable; docs/dataset-format.md lists them):

=========================  =================================================================
``not-a-dataset``          DIR has no dataset.json / index.jsonl, or dataset.json is wrong
``version``                dataset.json or annotations.json has an unknown format/version
``bad-index``              a line of index.jsonl is not a JSON object with a plain string "id"
                           (e.g. a torn last line); every reader skips such a line
``duplicate-frame``        an id appears twice in index.jsonl (readers use the first line)
``missing-frame``          index.jsonl lists a frame whose folder is missing
``unindexed-frame``        a frame folder exists that index.jsonl does not list
``missing-file``           a file of the layout is missing
``bad-json``               a JSON file cannot be parsed or lacks a field
``bad-image``              an image or EXR cannot be read
``wrong-shape``            an array's shape or dtype differs from the camera / the format
``nan``                    NaN or infinity in depth, normals, joints, cameras or mesh vertices
``bad-mesh``               a meshes/*.ply cannot be parsed (truncated, unknown property type,
                           non-integer count, not a PLY file) or has data after its last element
``empty-mesh``             a meshes/*.ply has no vertices or no faces
``bad-faces``              a meshes/*.ply has face indices outside its vertices
``bad-label``              mask values outside the label set
``depth-mask-mismatch``    depth > 0 exactly where mask > 0 does not hold, or depth < 0
``not-unit-normal``        foreground normals not unit length, or background normals not 0
``camera-inconsistent``    K malformed, cTw not rigid, camera.json differs from scene.json,
                           or joints2d differ from the projection of joints3d_world
``view-count``             number of view folders differs from the scene's cameras
``missing-texture``        at least 1 % of a view's rgb.png pixels are exact magenta (255, 0, 255),
                           the colour Cycles renders for an image texture it failed to load
``instance-mismatch``      (version 2) instance.png disagrees with mask.png's classes, an amodal
                           mask misses visible pixels of its instance, or the per-view instance
                           statistics in annotations.json disagree with the masks
=========================  =================================================================
"""
from __future__ import annotations

import json
import os
from dataclasses import dataclass

import numpy as np

from hoi_core.data import format as fmt
from hoi_core.data import ply
from hoi_core.errors import InputError
from hoi_core.geometry.transforms import is_rigid as _rigid  # the one rigid check (RIGID_TOL)


# Cycles renders an image texture it failed to load as this exact colour; a view with at least
# this share of such pixels is reported as ``missing-texture``
MISSING_TEXTURE_RGB = (255, 0, 255)
MISSING_TEXTURE_SHARE = 0.01


@dataclass(frozen=True)
class Problem:
    code: str
    where: str
    message: str

    def __str__(self) -> str:
        return f"{self.code}: {self.where}: {self.message}"


def _json(path, problems, where):
    try:
        with open(path, encoding="utf-8") as f:
            return json.load(f)
    except FileNotFoundError:
        problems.append(Problem("missing-file", where, f"{os.path.basename(path)} is missing"))
    except (OSError, ValueError) as e:
        problems.append(Problem("bad-json", where, f"{os.path.basename(path)}: {e}"))
    except RecursionError:
        problems.append(Problem("bad-json", where, f"{os.path.basename(path)}: JSON nested too deeply"))
    return None


def check_camera(cam, where, problems) -> bool:
    try:
        K = np.asarray(cam["K"], dtype=np.float64)
        cTw = np.asarray(cam["cTw"], dtype=np.float64)
        w, h = int(cam["width"]), int(cam["height"])
    except (KeyError, TypeError, ValueError) as e:
        problems.append(Problem("bad-json", where, f"camera.json needs K, cTw, width, height ({e})"))
        return False
    if K.shape != (3, 3) or cTw.shape != (4, 4):
        problems.append(Problem("camera-inconsistent", where, f"K {K.shape} / cTw {cTw.shape}: need 3x3 / 4x4"))
        return False
    if not (np.isfinite(K).all() and np.isfinite(cTw).all()):
        problems.append(Problem("nan", where, "camera K or cTw is not finite"))
        return False
    ok = True
    if not (K[0, 0] > 0 and K[1, 1] > 0 and K[0, 1] == 0 and K[1, 0] == 0 and np.allclose(K[2], [0, 0, 1])):
        problems.append(Problem("camera-inconsistent", where, f"K is not [[fx,0,cx],[0,fy,cy],[0,0,1]]: {K.tolist()}"))
        ok = False
    if not _rigid(cTw):
        problems.append(Problem("camera-inconsistent", where, "cTw is not a rigid transform"))
        ok = False
    if w < 1 or h < 1:
        problems.append(Problem("camera-inconsistent", where, f"width/height must be >= 1, got {w}x{h}"))
        ok = False
    return ok


def check_view(vdir, where, scene_cam, ann_view, joints_w, problems, normal_tol=1e-3, version=fmt.VERSION,
               instances=None) -> None:
    from hoi_core.data.reader import read_exr, read_png

    for name in fmt.view_files(version):
        if not os.path.isfile(os.path.join(vdir, name)):
            problems.append(Problem("missing-file", where, f"{name} is missing"))
    cam = _json(os.path.join(vdir, fmt.CAMERA_JSON), problems, where)
    cam_ok = cam is not None and check_camera(cam, where, problems)
    if cam_ok and scene_cam is not None:
        same = (np.allclose(cam["K"], scene_cam["K"]) and np.allclose(cam["cTw"], scene_cam["cTw"])
                and cam["width"] == scene_cam["width"] and cam["height"] == scene_cam["height"])
        if not same:
            problems.append(Problem("camera-inconsistent", where, "camera.json differs from the scene.json camera"))
    arrays = {}
    for key, name, reader in (("rgb", fmt.RGB_PNG, read_png), ("mask", fmt.MASK_PNG, read_png),
                              ("depth", fmt.DEPTH_EXR, read_exr), ("normal", fmt.NORMAL_EXR, read_exr)):
        p = os.path.join(vdir, name)
        if not os.path.isfile(p):
            continue
        try:
            arrays[key] = reader(p, key)
        except Exception as e:  # any unreadable file is reported, never crashes the checker
            problems.append(Problem("bad-image", where, f"{name}: {type(e).__name__}: {e}"))
    rgb = arrays.get("rgb")
    if rgb is not None and rgb.ndim == 3 and rgb.shape[2] == 3 and rgb.size:
        share = float(np.all(rgb == MISSING_TEXTURE_RGB, axis=-1).mean())
        if share >= MISSING_TEXTURE_SHARE:
            problems.append(Problem("missing-texture", where,
                                    f"{fmt.RGB_PNG}: {share:.1%} of the pixels are exact magenta (255, 0, 255), "
                                    "the colour Cycles renders for an image texture it could not load "
                                    "(check the pictures in the dataset's textures/ and the render log)"))
    if not cam_ok:
        return
    H, W = int(cam["height"]), int(cam["width"])
    expect = {"rgb": ((H, W, 3), np.uint8), "mask": ((H, W), np.uint8),
              "depth": ((H, W), np.float32), "normal": ((H, W, 3), np.float32)}
    for key, (shape, dtype) in expect.items():
        a = arrays.get(key)
        if a is not None and (a.shape != shape or a.dtype != dtype):
            problems.append(Problem("wrong-shape", where, f"{key} is {a.dtype} {a.shape}, expected {np.dtype(dtype)} {shape}"))
            arrays.pop(key)
    mask, depth, normal = arrays.get("mask"), arrays.get("depth"), arrays.get("normal")
    if mask is not None:
        bad = sorted(set(np.unique(mask).tolist()) - set(fmt.LABEL_NAMES))
        if bad:
            problems.append(Problem("bad-label", where, f"mask has values {bad} outside {sorted(fmt.LABEL_NAMES)}"))
    if version >= 2 and mask is not None:
        check_instances(vdir, where, mask, (H, W), ann_view, instances, problems)
    if depth is not None:
        if not np.isfinite(depth).all():
            problems.append(Problem("nan", where, f"depth has {int((~np.isfinite(depth)).sum())} non-finite pixels"))
        elif (depth < 0).any():
            problems.append(Problem("depth-mask-mismatch", where, "depth has negative values"))
        elif mask is not None:
            n_bad = int(((depth > 0) != (mask > 0)).sum())
            if n_bad:
                problems.append(Problem("depth-mask-mismatch", where,
                                        f"{n_bad} pixels where (depth > 0) != (mask > 0)"))
    if normal is not None:
        if not np.isfinite(normal).all():
            problems.append(Problem("nan", where, "normal has non-finite pixels"))
        elif mask is not None:
            nn = np.linalg.norm(normal, axis=-1)
            fg = mask > 0
            if fg.any() and np.abs(nn[fg] - 1).max() > normal_tol:
                problems.append(Problem("not-unit-normal", where, f"foreground |n| deviates from 1 by {np.abs(nn[fg] - 1).max():.3g}"))
            if (~fg).any() and nn[~fg].max() > 0:
                problems.append(Problem("not-unit-normal", where, "background normals are not 0"))
    if ann_view is not None and joints_w is not None:
        uv = np.asarray(ann_view.get("joints2d", []), dtype=np.float64)
        if uv.shape != (len(joints_w), 2) or not np.isfinite(uv).all():
            problems.append(Problem("nan" if uv.size and not np.isfinite(uv).all() else "wrong-shape",
                                    where, f"joints2d shape {uv.shape}"))
        else:
            K, cTw = np.asarray(cam["K"]), np.asarray(cam["cTw"])
            pc = joints_w @ cTw[:3, :3].T + cTw[:3, 3]
            proj = (pc @ K.T)[:, :2] / pc[:, 2:3]
            err = np.abs(proj - uv).max()
            if err > 1e-3:
                problems.append(Problem("camera-inconsistent", where,
                                        f"joints2d differ from the projection of joints3d_world by {err:.3g} px"))


def check_instances(vdir, where, mask, shape, ann_view, instances, problems) -> None:
    """Version-2 labels of one view: instance.png vs mask.png, amodal ⊇ visible, statistics."""
    from hoi_core.data.reader import read_png

    p = os.path.join(vdir, fmt.INSTANCE_PNG)
    if not os.path.isfile(p):
        return  # reported as missing-file
    try:
        inst = read_png(p, "instance")
    except Exception as e:
        problems.append(Problem("bad-image", where, f"{fmt.INSTANCE_PNG}: {type(e).__name__}: {e}"))
        return
    if inst.shape != shape or inst.dtype != np.uint8:
        problems.append(Problem("wrong-shape", where, f"instance is {inst.dtype} {inst.shape}, expected uint8 {shape}"))
        return
    lut = np.asarray(fmt.class_of_instance_lut(), np.uint8)
    n_bad = int((lut[inst] != mask).sum())
    if n_bad:
        problems.append(Problem("instance-mismatch", where, f"{n_bad} pixels where instance.png's class differs from mask.png"))
    known = {int(i["id"]): i for i in instances or [] if isinstance(i, dict) and "id" in i}
    extra = sorted(set(np.unique(inst).tolist()) - {0} - set(known))
    if extra:
        problems.append(Problem("instance-mismatch", where, f"instance ids {extra} are not in annotations.json instances"))
    stats = {int(s["id"]): s for s in (ann_view or {}).get("instances", []) if isinstance(s, dict) and "id" in s}
    for iid, info in sorted(known.items()):
        name = info.get("name", "")
        vis = inst == iid
        st = stats.get(iid)
        if st is None:
            problems.append(Problem("instance-mismatch", where, f"annotations.json has no statistics for instance {name}"))
            continue
        if int(st.get("px_count_visib", -1)) != int(vis.sum()):
            problems.append(Problem("instance-mismatch", where,
                                    f"{name}: px_count_visib {st.get('px_count_visib')} but instance.png has {int(vis.sum())}"))
        if info.get("class") == "table":
            continue
        ap = os.path.join(vdir, fmt.amodal_png(name))
        if not os.path.isfile(ap):
            problems.append(Problem("missing-file", where, f"{fmt.amodal_png(name)} is missing"))
            continue
        try:
            am = read_png(ap, "amodal")
        except Exception as e:
            problems.append(Problem("bad-image", where, f"{fmt.amodal_png(name)}: {type(e).__name__}: {e}"))
            continue
        if am.shape != shape:
            problems.append(Problem("wrong-shape", where, f"{fmt.amodal_png(name)} is {am.shape}, expected {shape}"))
            continue
        am = am > 127
        missed = int((vis & ~am).sum())
        if missed:
            problems.append(Problem("instance-mismatch", where, f"{fmt.amodal_png(name)} misses {missed} visible pixels"))
        if int(st.get("px_count_all", -1)) != int(am.sum()):
            problems.append(Problem("instance-mismatch", where,
                                    f"{name}: px_count_all {st.get('px_count_all')} but the amodal mask has {int(am.sum())}"))


def check_mesh(path, name, where, problems) -> None:
    """One ``meshes/*.ply``, read by the readers' PLY reader (:mod:`hoi_core.data.ply`): ``bad-mesh``
    when it cannot be parsed or has data after its last element, then ``empty-mesh`` / ``nan`` /
    ``bad-faces`` (:func:`ply.mesh_issues`)."""
    try:
        m = ply.read_ply(path, check=False)
    except ply.PlyError as e:
        problems.append(Problem("bad-mesh", where, f"{name}: {e.reason}"))
        return
    if m.trailing:
        problems.append(Problem("bad-mesh", where, f"{name}: {m.trailing} after the last element (the header's "
                                                   "counts do not describe the file: padded or overwritten?)"))
    for code, msg in ply.mesh_issues(m.vertices, m.faces):
        problems.append(Problem(code, where, f"{name}: {msg}"))


def check_frame(root, fid, problems, version=fmt.VERSION) -> None:
    fdir = fmt.frame_dir(root, fid)
    where = f"frames/{fid}"
    for name in fmt.FRAME_FILES:
        if not os.path.isfile(os.path.join(fdir, name)):
            problems.append(Problem("missing-file", where, f"{name} is missing"))
    for name in fmt.MESH_FILES:
        if os.path.isfile(os.path.join(fdir, name)):
            check_mesh(os.path.join(fdir, name), name, where, problems)
    scene = _json(os.path.join(fdir, fmt.SCENE_JSON), problems, where)
    ann = _json(os.path.join(fdir, fmt.ANNOTATIONS_JSON), problems, where)
    cams = scene.get("cameras") if isinstance(scene, dict) else None
    joints_w = None
    ann_views = None
    if isinstance(ann, dict):
        if ann.get("format") != "hoi-annotations" or ann.get("version") != version:
            problems.append(Problem("version", where, f"annotations.json format/version {ann.get('format')!r}/{ann.get('version')!r}"))
        try:
            joints_w = np.asarray(ann["hand"]["joints3d_world"], dtype=np.float64)
            ann_views = ann["views"]
            for k in ("wTh",):
                if not _rigid(ann["hand"][k]):
                    problems.append(Problem("camera-inconsistent", where, f"hand.{k} is not rigid"))
            if not _rigid(ann["object"]["wTo"]):
                problems.append(Problem("camera-inconsistent", where, "object.wTo is not rigid"))
        except (KeyError, TypeError, ValueError) as e:
            problems.append(Problem("bad-json", where, f"annotations.json lacks {e}"))
            joints_w = None
        if joints_w is not None and (joints_w.shape != (21, 3) or not np.isfinite(joints_w).all()):
            problems.append(Problem("nan" if joints_w.size == 63 else "wrong-shape", where,
                                    f"joints3d_world must be finite (21, 3), got {joints_w.shape}"))
            joints_w = None
    vroot = os.path.join(fdir, "views")
    names = sorted(os.listdir(vroot)) if os.path.isdir(vroot) else []
    n_expected = len(cams) if isinstance(cams, list) else None
    if n_expected is not None and len(names) != n_expected:
        problems.append(Problem("view-count", where, f"{len(names)} view folders, scene.json has {n_expected} cameras"))
    if ann_views is not None and n_expected is not None and len(ann_views) != n_expected:
        problems.append(Problem("view-count", where, f"annotations.json has {len(ann_views)} views, scene has {n_expected}"))
    for i, name in enumerate(names):
        sc = cams[i] if isinstance(cams, list) and i < len(cams) else None
        av = ann_views[i] if isinstance(ann_views, list) and i < len(ann_views) else None
        check_view(os.path.join(vroot, name), f"{where}/views/{name}", sc, av, joints_w, problems,
                   version=version, instances=ann.get("instances") if isinstance(ann, dict) else None)


def check_dataset(root, max_frames: int | None = None) -> list[Problem]:
    """All problems of the dataset at ``root`` (an empty list: valid)."""
    root = os.fspath(root)
    problems: list[Problem] = []
    info = _json(os.path.join(root, fmt.DATASET_JSON), problems, ".")
    if info is None:
        return [Problem("not-a-dataset", root, "no readable dataset.json (render a planned job into it first)")]
    if not isinstance(info, dict):
        info = {}
    if info.get("format") != fmt.FORMAT or info.get("version") not in fmt.READ_VERSIONS:
        problems.append(Problem("version", "dataset.json",
                                f"format {info.get('format')!r} version {info.get('version')!r}; this reader knows "
                                f"{fmt.FORMAT} {', '.join(map(str, fmt.READ_VERSIONS))}"))
        return problems
    version = int(info["version"])
    ipath = os.path.join(root, fmt.INDEX)
    if not os.path.isfile(ipath):
        return problems + [Problem("not-a-dataset", root, "index.jsonl is missing (no frame complete)")]
    try:
        entries, issues = fmt.parse_index(ipath)     # the readers' rule: bad lines are skipped
    except InputError as e:
        return problems + [Problem("bad-index", fmt.INDEX, str(e))]
    for it in issues:
        problems.append(Problem(it.code, f"{fmt.INDEX}:{it.line}", it.message + "; readers skip this line"))
    ids = [e["id"] for e in entries]
    fr = os.path.join(root, fmt.FRAMES)
    on_disk = {d for d in (os.listdir(fr) if os.path.isdir(fr) else []) if not d.startswith(".")}
    for d in sorted(on_disk - set(ids)):
        problems.append(Problem("unindexed-frame", f"frames/{d}", "folder exists but index.jsonl does not list it"))
    for fid in ids[:max_frames] if max_frames else ids:
        if fid not in on_disk:
            problems.append(Problem("missing-frame", f"frames/{fid}", "listed in index.jsonl but the folder is missing"))
            continue
        check_frame(root, fid, problems, version)
    return problems
