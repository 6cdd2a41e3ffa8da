"""``hoi eval multiview --method image-only|svho --wrist estimate|gt``: the multi-view protocol for the
image-only reconstruction, with SVHO beside it on the same view subsets.

Protocol (SVHO §4.4.2, as :func:`hoi_core.eval.svho.eval_multiview`): for each view count v, per
frame a random subset of v views is drawn, ``repeats`` times (one seeded generator, so every method sees
the same subsets); per repeat the metrics are averaged over frames, and tables give mean ± std over
repeats. Frames where the method fails (no hand found, no object surface) are counted per row and
left out of that row's means — never silently dropped.

Alignments (each named in every table): ``hand-frame`` (iHOI: meshes in their own hand frames, the
prediction in the *estimated* one — no alignment), ``gf`` (gSDF/AlignSDF: hand-driven scale +
translation ICP applied to both parts) and ``world`` (the calibrated world frame, nothing aligned: what
a rig user gets). Hand MPJPE / MPVPE (mm) are world-frame distances to the annotated joints / the
ground-truth hand mesh (the same built-in hand topology), no alignment; SVHO's hand is a decoded mesh
without joints, so it has none.

Methods: ``image-only`` (this project's default; the ablation rows ``object: hull`` and
``object: resolver`` come from the same run), ``svho`` (the shipped SVHO model: ``--wrist gt`` is its
own protocol, ``--wrist estimate`` crops around the hand frame fitted by the image-only route).
"""
from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np

from hoi_core.errors import HoiError, InputError
from hoi_core.eval.svho import COLUMN_NAMES, _fmt, _metric_row, gt_meshes_h
from hoi_core.data import format as fmt
from hoi_core.data.frames import frame_wTh, list_frames, mesh_path, view_names
from hoi_core.data.frames import read_json as _read_json

ALIGNS = ("hand-frame", "gf", "world")
EXTRA = ["hand_mpjpe_mm", "hand_mpvpe_mm"]
COLUMNS = COLUMN_NAMES + EXTRA


def _gt(frame: Path) -> dict:
    from hoi_core.result import read_ply
    ann = _read_json(frame / fmt.ANNOTATIONS_JSON, "annotations")
    gt = gt_meshes_h(frame)          # "hand" None: a real dataset imported without MANO (no hand mesh)
    world = {}
    for p in ("hand", "object"):
        if gt[p] is None:
            world[p] = None
            continue
        m = read_ply(mesh_path(frame, p))
        world[p] = (m.vertices.astype(np.float64), m.faces.astype(np.int64))
    return {"h": gt, "w": world, "wTh": frame_wTh(frame),
            "joints_w": np.asarray(ann["hand"]["joints3d_world"], np.float64)}


def _metrics(pred_h: dict, pred_w: dict, gt: dict, aligns, n: int, seed: int, parts=("hand", "object")) -> dict:
    from hoi_core.eval.metrics import evaluate_pair
    out = {}
    for a in aligns:
        P, G = (pred_w, gt["w"]) if a == "world" else (pred_h, gt["h"])
        rec = evaluate_pair(P.get("hand"), G["hand"], P.get("object"), G["object"], parts=parts,
                            align="hand-frame" if a == "world" else a, n=n, seed=seed)
        out[a] = _metric_row(rec)
    return out


def _to_world(m, wTh):
    if m is None:
        return None
    v, f = m
    return (np.asarray(v, np.float64) @ wTh[:3, :3].T + wTh[:3, 3], f)


def _mesh(mr):
    return (mr.vertices, mr.faces) if mr is not None and mr.ok else None


def eval_multiview_estimate(dataset, out, methods=("image-only", "svho"), wrists=("estimate",), repeats: int = 6,
                            view_counts=None, max_views: int = 8, aligns=ALIGNS, split: str | None = "test",
                            max_frames: int | None = None, n_samples: int = 30000, seed: int = 0,
                            est=None, svho_checkpoint=None, segmenter=None, keypoints=None, resolver=None,
                            ablation: bool = True, quiet: bool = False, oracle_2d_px: float | None = None) -> dict:
    """See the module docstring. ``oracle_2d_px``: replace the 2D networks by the annotations (one-hot
    rendered masks; ``joints2d`` + Gaussian noise of that many pixels, confidence 0.9 where the joint's
    pixel is labelled hand, else 0.2) — the upper bound of the geometric stages, an ablation only."""
    from hoi_core.infer.image_only import Estimator, HandNotFound, estimate, load_image_views, predict_2d
    from hoi_core.infer.reconstruct import decode_part, fuse_indices, predict_views

    for m in methods:
        if m not in ("image-only", "svho"):
            raise InputError(f"--method {m!r}: choose image-only or svho")
    for w in wrists:
        if w not in ("estimate", "gt"):
            raise InputError(f"--wrist {w!r}: choose estimate or gt")
    for a in aligns:
        if a not in ALIGNS:
            raise InputError(f"--align {a!r}: choose from {', '.join(ALIGNS)}")
    if repeats < 1 or max_views < 1:
        raise InputError("--repeats and --max-views must be positive")
    if max_frames is not None and max_frames < 1:
        raise InputError(f"--max-frames {max_frames}: must be at least 1")
    from hoi_core.data.real import resolve_dataset      # KIND:PATH (DexYCB, HO-3D, ObMan): imported once
    dataset, split = resolve_dataset(dataset, split, limit=max_frames, quiet=quiet)
    frames = list_frames(dataset, split)
    if max_frames is not None:
        frames = frames[:max_frames]
    if not frames:
        raise InputError(f"--dataset {dataset}: no frames in split {split!r}")
    from hoi_core.eval.svho import note_hand_mesh_absent
    note_hand_mesh_absent(frames, dataset, quiet)
    n_avail = min(len(view_names(f)) for f in frames)
    counts = sorted(set(int(v) for v in view_counts)) if view_counts else list(range(1, max_views + 1))
    if not counts or counts[0] < 1:
        raise InputError(f"--views {view_counts}: view counts must be positive integers")
    too_many = [c for c in counts if c > n_avail]
    if too_many:
        raise InputError(f"--views {','.join(map(str, too_many))}: the frames have only {n_avail} views "
                         f"(the smallest frame of {dataset})")
    if est is None:
        from hoi_core.models.weights import FILES, HERE
        have_resolver = bool(resolver) or (HERE / FILES["resolver"]).is_file()
        est = Estimator.load(segmenter, keypoints, resolver, svho_checkpoint, need_resolver=ablation and have_resolver,
                             need_svho="svho" in methods or ablation)
    rng = np.random.default_rng(seed)
    records: dict = {}     # (row name, align, v) -> {repeat: [metric rows]}
    failures: dict = {}    # (row name, v) -> count
    t0 = time.perf_counter()

    def add(name, align, v, r, row):
        records.setdefault((name, align, v), {}).setdefault(r, []).append(row)

    for fi, frame in enumerate(frames):
        gt = _gt(frame)
        vdata = load_image_views(frame, None)
        p2d = predict_2d(est, vdata) if oracle_2d_px is None else oracle_2d(frame, vdata, oracle_2d_px, seed + fi)
        cache: dict = {}
        for v in counts:
            for r in range(repeats):
                subset = tuple(sorted(rng.choice(len(vdata), size=v, replace=False).tolist()))
                for wrist in wrists:
                    key = (subset, wrist)
                    if key not in cache:
                        cache[key] = _evaluate_subset(est, vdata, p2d, subset, wrist, gt, methods, aligns,
                                                      n_samples, seed + fi, ablation, estimate, HandNotFound,
                                                      predict_views, fuse_indices, decode_part)
                    for name, res in cache[key].items():
                        if res is None:
                            failures[(name, v)] = failures.get((name, v), 0) + 1
                            continue
                        for a, row in res.items():
                            add(name, a, v, r, row)
        if not quiet:
            print(f"[{fi + 1}/{len(frames)}] {frame.name}: {len(vdata)} views, {time.perf_counter() - t0:.0f} s",
                  flush=True)
    rows = []
    import warnings
    for (name, align, v), reps in sorted(records.items()):
        with warnings.catch_warnings():      # all-NaN columns (e.g. no GT hand mesh) are "—", not warnings
            warnings.simplefilter("ignore", RuntimeWarning)
            per_rep = np.array([np.nanmean(np.array(x, dtype=float), axis=0) for x in reps.values()])
            rows.append({"method": name, "align": align, "views": v, "mean": np.nanmean(per_rep, 0).tolist(),
                         "std": np.nanstd(per_rep, 0).tolist(),
                         "frames": int(np.mean([len(x) for x in reps.values()])),
                         "failures": failures.get((name, v), 0)})
    for (name, v), nf in failures.items():   # rows where every frame failed
        if not any(r["method"] == name and r["views"] == v for r in rows):
            rows.append({"method": name, "align": "—", "views": v, "mean": [np.nan] * len(COLUMNS),
                         "std": [np.nan] * len(COLUMNS), "frames": 0, "failures": nf})
    return _write(out, rows, dataset, frames, repeats, est, seed, aligns, time.perf_counter() - t0, quiet)


def oracle_2d(frame: Path, vdata, sigma_px: float, seed: int):
    """Views2D from a rendered frame's annotations (see ``oracle_2d_px``)."""
    from hoi_core.infer.image_only import Views2D
    from hoi_core.data.frames import load_view
    ann = _read_json(frame / fmt.ANNOTATIONS_JSON, "annotations")
    rng = np.random.default_rng(seed)
    probs, uv, conf = [], [], []
    for i, v in enumerate(vdata):
        m = load_view(frame, v.name, with_mask=True).mask
        probs.append(np.eye(5, dtype=np.float32)[np.clip(m, 0, 4)])
        a = ann["views"][i]
        j = np.asarray(a["joints2d"], np.float64)
        H, W = m.shape
        u = np.clip(j[:, 0].astype(int), 0, W - 1)
        vv = np.clip(j[:, 1].astype(int), 0, H - 1)
        vis = (m[vv, u] == 1) & np.asarray(a.get("joints_in_image", [True] * 21), bool)
        uv.append(j + rng.normal(0, sigma_px, j.shape))
        conf.append(np.where(vis, 0.9, 0.2))
    return Views2D(probs, [None] * len(vdata), np.asarray(uv), np.asarray(conf), silhouette_weight=1.0)


def _evaluate_subset(est, vdata, p2d, subset, wrist, gt, methods, aligns, n, seed, ablation, estimate,
                     HandNotFound, predict_views, fuse_indices, decode_part) -> dict:
    """{row name: {align: metric row} | None (failed)} for one view subset."""
    wTh_gt = gt["wTh"] if wrist == "gt" else None
    out = {}
    tag = f" ({wrist} wrist)"
    from hoi_core.infer.image_only import DEFAULT_OBJECT_MODE
    mode = DEFAULT_OBJECT_MODE
    if ablation and est.resolver is not None:
        mode = "resolver+svho" if est.svho is not None else "resolver"
    try:
        r = estimate(est, vdata, p2d, list(subset), object_mode=mode, wTh_gt=wTh_gt)
    except HandNotFound:
        r = None
    if r is None:
        for m in methods:
            out[("image-only" if m == "image-only" else "svho") + tag] = None
        return out
    wTh = r["wTh"]
    hand_h = r["hand"]
    fit = r["fit"]
    mp = float(np.linalg.norm(fit.joints_w - gt["joints_w"], axis=-1).mean() * 1000)
    gv = None if gt["w"]["hand"] is None else gt["w"]["hand"][0]
    mv = (float(np.linalg.norm(fit.vertices_w - gv, axis=-1).mean() * 1000)
          if gv is not None and len(gv) == len(fit.vertices_w) else np.nan)
    if "image-only" in methods:
        obj = _mesh(r["stages"][DEFAULT_OBJECT_MODE])
        pred_h = {"hand": hand_h, "object": obj}
        pred_w = {"hand": (fit.vertices_w, hand_h[1]), "object": _to_world(obj, wTh)}
        res = _metrics(pred_h, pred_w, gt, aligns, n, seed)
        for a in res:
            res[a] = list(res[a]) + [mp, mv]
        out["image-only" + tag] = res
        if ablation:
            for stage, mr in r["stages"].items():
                if stage == DEFAULT_OBJECT_MODE:
                    continue
                o = _mesh(mr)
                res = _metrics({"hand": hand_h, "object": o}, {"hand": (fit.vertices_w, hand_h[1]),
                                                                "object": _to_world(o, wTh)},
                               gt, ("hand-frame",), n, seed, parts=("object",))
                out[f"image-only, object: {stage}" + tag] = {a: list(x) + [np.nan, np.nan] for a, x in res.items()}
    if "svho" in methods and est.svho is not None:
        try:
            pred = predict_views(est.svho, [vdata[i] for i in subset], wTh)
        except InputError:   # an estimated hand frame behind a camera: SVHO cannot crop, a failure
            out["svho" + tag] = None
            return out
        idx = fuse_indices(est.svho, pred, None, "mean")
        meshes = {}
        for p in ("hand", "object"):
            _, m, _ = decode_part(est.svho, p, idx[p], est.svho.ae_hand.cfg.res)
            meshes[p] = _mesh(m)
        if meshes["hand"] is None and meshes["object"] is None:
            out["svho" + tag] = None
        else:
            pw = {p: _to_world(m, wTh) for p, m in meshes.items()}
            res = _metrics(meshes, pw, gt, aligns, n, seed)
            out["svho" + tag] = {a: list(x) + [np.nan, np.nan] for a, x in res.items()}
    return out


def _write(out, rows, dataset, frames, repeats, est, seed, aligns, seconds, quiet) -> dict:
    from hoi_core import atomic
    from hoi_core.atomic import write_text as atomic_write_text
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic.open_write(out / "multiview_estimate.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "align", "views", "frames", "failures"]
                   + [f"{c}_{s}" for c in COLUMNS for s in ("mean", "std")])
        for r in rows:
            w.writerow([r["method"], r["align"], r["views"], r["frames"], r["failures"]]
                       + [f"{x:.6g}" for pair in zip(r["mean"], r["std"]) for x in pair])
    md = [f"Multi-view evaluation, image-only route and SVHO: {len(frames)} frames of {dataset}, {repeats} repeats "
          "of random view subsets per view count, mean ± std over repeats; failures = (frame, repeat) samples "
          "where the method produced nothing (left out of the means). Models: "
          + ", ".join(f"{k} {Path(v).name}" for k, v in est.paths.items()) + ".", ""]
    for align in aligns:
        md += [f"### alignment `{align}`", "",
               "| method | views | failures | " + " | ".join(COLUMNS) + " |", "|---" * (len(COLUMNS) + 3) + "|"]
        for r in sorted((r for r in rows if r["align"] == align), key=lambda r: (r["method"], r["views"])):
            md.append(f"| {r['method']} | {r['views']} | {r['failures']} | "
                      + " | ".join(_fmt(m, s, 2 if c in EXTRA else 3) for m, s, c in zip(r["mean"], r["std"], COLUMNS)) + " |")
        md.append("")
    atomic_write_text(out / "multiview_estimate.md", "\n".join(md))
    summary = {"frames": len(frames), "repeats": repeats, "rows": rows, "columns": COLUMNS, "seconds": seconds,
               "models": est.paths, "seed": seed, "dataset": str(dataset)}
    atomic_write_text(out / "multiview_estimate.json", json.dumps(summary, indent=1, allow_nan=True))
    if not quiet:
        print("\n".join(md))
    if not rows:
        raise HoiError(f"{dataset}: nothing could be evaluated (every sample failed)")
    return summary
