"""``hoi eval ihoi``: iHOI under its own protocol, with the thesis's robustness study and ablations.

Protocol (iHOI, ../shared/reference/evaluation-protocols.md §2.2): the predicted object in the hand
frame it was predicted in, the ground-truth object in the annotated hand frame, **no alignment**;
Chamfer distance (cm²) and F@5 mm / F@10 mm on 24 000 surface samples per mesh (iHOI's 2 × NUM_POINTS;
:mod:`hoi_core.eval.metrics`), the SDF decoded on a 64³ grid as iHOI does.

Samples: for each frame of ``--split`` and each view count v of ``--views``, ``--per-frame`` view
subsets of size v drawn with one seeded generator (so every row sees the same subsets). Rows:

- one per (model, hand source, v): hand sources (Table 4.5) ``gt`` — the annotated hand; ``noisy`` —
  the annotation with N(0, 0.1 rad) per joint angle and the wrist moved by N(0, 5°) / N(0, 1 cm) per
  axis (the training noise); ``estimate`` — the image-only hand fit to the 2D networks of the views
  used (one view: the single-view fit). Several ``--checkpoint NAME=PATH`` give the embedding
  ablations (Tables 4.3/4.4) on the same samples. With 2+ views the SDF is also carved by the views'
  occlusion-aware hull (``+hull`` rows; ``--no-carve`` leaves them out).
- ``svho`` (with ``--svho``): the shipped SVHO classifier on the same views, cropped around the same
  hand frame (annotated for ``gt``, fitted for ``estimate``).

Also per row: failures (no hand found, no surface), the hand's MPJPE (mm, world, annotated joints) for
the estimated hand, and — for the first model with the estimated hand — the test-time refinement's
penetration before/after (the object is frozen, so refinement changes only the hand).
"""
from __future__ import annotations

import csv
import json
import time
import warnings
from pathlib import Path

import numpy as np

from hoi_core.errors import HoiError, InputError

HANDS = ("gt", "noisy", "estimate")
COLUMNS = ["object_chamfer_cm2", "object_fscore@5mm", "object_fscore@10mm", "hand_mpjpe_mm",
           "pen_before_mm", "pen_after_mm"]


def noisy_hand(hand, rng, theta_sigma: float = 0.1, rot_deg: float = 5.0, trans: float = 0.01):
    from dataclasses import replace

    from hoi_core.hand import limits as hand_limits
    from hoi_core.geometry.transforms import random_rotation
    d = np.eye(4)
    d[:3, :3] = random_rotation(rng, np.deg2rad(rot_deg))
    d[:3, 3] = rng.normal(size=3) * trans
    hp = hand_limits.clamp(hand.hand_pose + rng.normal(size=45) * theta_sigma, hand.side)
    return replace(hand, wTh=hand.wTh @ d, hand_pose=hp, source="noisy")


def _object_metrics(mesh, gt_obj, n: int, seed: int):
    from hoi_core.eval.metrics import evaluate_pair
    rec = evaluate_pair(None, None, mesh, gt_obj, parts=("object",), align="hand-frame", n=n, seed=seed)
    o = rec.get("object")
    if o is None:
        return None
    return [o["chamfer_cm2"], o["fscore"]["5mm"], o["fscore"]["10mm"]]


def eval_ihoi(dataset, out, checkpoints: dict | None = None, hands=HANDS, view_counts=(1,), per_frame: int = 2,
              split: str | None = "test", max_frames: int | None = None, carve: bool = True, svho: bool = True,
              refine: bool = True, res: int = 64, n_samples: int = 24000, seed: int = 0, est=None,
              quiet: bool = False) -> dict:
    from hoi_core.geometry.marching import grid_to_mesh
    from hoi_core.eval.estimate import _gt
    from hoi_core.infer.ihoi import carve_by_hull, hand_from_annotations, hand_from_fit, predict_sdf, refine_hand
    from hoi_core.infer.image_only import Estimator, HandNotFound, fit_hand_views, load_image_views, predict_2d
    from hoi_core.models.ihoi import IHOI
    from hoi_core.data.frames import list_frames

    for h in hands:
        if h not in HANDS:
            raise InputError(f"--hand {h!r}: choose from {', '.join(HANDS)}")
    if per_frame < 1:
        raise InputError(f"--per-frame {per_frame}: must be at least 1")
    if not checkpoints:
        from hoi_core.models.weights import path as shipped
        checkpoints = {"ihoi": shipped("ihoi")}
    models = {name: IHOI.load(p)[0] for name, p in checkpoints.items()}
    frames = list_frames(dataset, split)
    if max_frames is not None:
        frames = frames[:max_frames]
    if not frames:
        raise InputError(f"--dataset {dataset}: no frames in split {split!r}")
    if est is None:
        est = Estimator.load(need_resolver=False, need_svho=svho)
    rng = np.random.default_rng(seed)
    recs: dict = {}
    fails: dict = {}
    first = next(iter(models))
    t0 = time.perf_counter()

    def add(key, row):
        if row is None:
            fails[key] = fails.get(key, 0) + 1
        else:
            recs.setdefault(key, []).append(row)

    for fi, frame in enumerate(frames):
        side = _side(frame)
        gt = _gt(frame)
        gt_obj = gt["h"]["object"]
        vdata = load_image_views(frame, None)
        p2d = predict_2d(est, vdata)
        hand_gt = hand_from_annotations(frame, side) if set(hands) - {"estimate"} else None
        for v in view_counts:
            if v > len(vdata):
                raise InputError(f"--views {v}: {frame} has only {len(vdata)} views")
            for _ in range(per_frame):
                sel = sorted(rng.choice(len(vdata), size=v, replace=False).tolist())
                vs = [vdata[i] for i in sel]
                nrng = np.random.default_rng(int(rng.integers(2**31)))
                for hs in hands:
                    mp = np.nan
                    try:
                        if hs == "estimate":
                            fit, _, _ = fit_hand_views(est, vdata, p2d, sel, side)
                            hand = hand_from_fit(fit, side)
                            mp = float(np.linalg.norm(fit.joints_w - gt["joints_w"], axis=-1).mean() * 1000)
                        else:
                            hand = noisy_hand(hand_gt, nrng) if hs == "noisy" else hand_gt
                    except HandNotFound:
                        for name in models:
                            add((name, hs, v), None)
                        if svho:
                            add(("svho", hs, v), None)
                        continue
                    sub2d = _subset(p2d, sel)
                    for name, model in models.items():
                        try:
                            pred = predict_sdf(model, vs, hand, res)
                        except InputError:
                            add((name, hs, v), None)
                            continue
                        pen = [np.nan, np.nan]
                        if refine and name == first and hs == "estimate":
                            _, st = refine_hand(pred.tsdf, pred.grid, hand)
                            pen = [st["penetration_max_mm_before"], st["penetration_max_mm_after"]]
                        for tag, tsdf in [("", pred.tsdf)] + ([("+hull", carve_by_hull(pred.tsdf, pred.grid, vs,
                                                                                         sub2d, hand))]
                                                              if carve and v >= 2 else []):
                            m = grid_to_mesh(tsdf, pred.grid)
                            row = _object_metrics((m.vertices, m.faces), gt_obj, n_samples, seed) if m.ok else None
                            add((name + tag, hs, v), None if row is None else row + [mp] + pen)
                    if svho and hs != "noisy" and est.svho is not None:
                        add(("svho", hs, v), _svho_row(est.svho, vs, hand.wTh, gt_obj, n_samples, seed, mp))
        if not quiet:
            print(f"[{fi + 1}/{len(frames)}] {frame.name}: {time.perf_counter() - t0:.0f} s", flush=True)
    rows = []
    for key in sorted(set(recs) | set(fails)):
        a = np.array(recs.get(key, []), dtype=float).reshape(-1, len(COLUMNS))
        with warnings.catch_warnings():       # all-NaN columns (MPJPE of annotated hands) stay NaN: "—"
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(a, 0) if len(a) else np.full(len(COLUMNS), np.nan)
            med = np.nanmedian(a, 0) if len(a) else np.full(len(COLUMNS), np.nan)
        rows.append({"method": key[0], "hand": key[1], "views": key[2], "n": len(a), "failures": fails.get(key, 0),
                     "mean": mean.tolist(), "median": med.tolist()})
    return _write(out, rows, dataset, frames, checkpoints, per_frame, seed, time.perf_counter() - t0, quiet, n_samples)


def _side(frame) -> str:
    from hoi_core.infer.image_only import _side_of
    return _side_of(Path(frame))


def _subset(p2d, sel):
    from hoi_core.infer.image_only import Views2D
    return Views2D([p2d.probs[i] for i in sel], [p2d.boxes[i] for i in sel], p2d.uv[sel], p2d.conf[sel],
                   silhouette_weight=p2d.silhouette_weight)


def _svho_row(model, vs, wTh, gt_obj, n, seed, mp):
    from hoi_core.infer.reconstruct import decode_part, fuse_indices, predict_views
    try:
        pred = predict_views(model, vs, wTh)
    except InputError:
        return None
    idx = fuse_indices(model, pred, None, "mean")
    _, m, _ = decode_part(model, "object", idx["object"], model.ae_object.cfg.res)
    if not m.ok:
        return None
    row = _object_metrics((m.vertices, m.faces), gt_obj, n, seed)
    return None if row is None else row + [mp, np.nan, np.nan]


def _fmt(x, d=3):
    return "—" if x is None or not np.isfinite(x) else f"{x:.{d}f}"


def _write(out, rows, dataset, frames, checkpoints, per_frame, seed, seconds, quiet, n_samples) -> dict:
    from hoi_core import atomic
    from hoi_core.atomic import write_text as atomic_write_text
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    with atomic.open_write(out / "ihoi.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["method", "hand", "views", "n", "failures"] + [f"{c}_{s}" for c in COLUMNS for s in ("mean", "median")])
        for r in rows:
            w.writerow([r["method"], r["hand"], r["views"], r["n"], r["failures"]]
                       + [f"{x:.6g}" for pair in zip(r["mean"], r["median"]) for x in pair])
    md = [f"iHOI protocol (object in the hand frame, no alignment; {n_samples} samples per mesh): {len(frames)} frames of {dataset}, "
          f"{per_frame} seeded view subset(s) per frame and view count. Mean (median) over samples; failures are "
          "samples with no output (left out of the means). Models: "
          + ", ".join(f"{k} = {Path(v).name}" for k, v in checkpoints.items()) + ".", "",
          "| method | hand | views | n | failures | object CD cm² | object F@5mm | object F@10mm | hand MPJPE mm "
          "| penetration mm before → after refine |", "|---" * 10 + "|"]
    for r in sorted(rows, key=lambda r: (r["views"], r["method"], r["hand"])):
        m, md_ = r["mean"], r["median"]
        md.append(f"| {r['method']} | {r['hand']} | {r['views']} | {r['n']} | {r['failures']} | "
                  f"{_fmt(m[0], 2)} ({_fmt(md_[0], 2)}) | {_fmt(m[1])} ({_fmt(md_[1])}) | {_fmt(m[2])} ({_fmt(md_[2])}) | "
                  f"{_fmt(m[3], 1)} | {_fmt(m[4], 1)} → {_fmt(m[5], 1)} |")
    md.append("")
    atomic_write_text(out / "ihoi.md", "\n".join(md))
    summary = {"frames": len(frames), "per_frame": per_frame, "rows": rows, "columns": COLUMNS, "seconds": seconds,
               "models": {k: str(v) for k, v in checkpoints.items()}, "seed": seed, "dataset": str(dataset)}
    atomic_write_text(out / "ihoi.json", json.dumps(summary, indent=1, allow_nan=True))
    if not quiet:
        print("\n".join(md))
    if not any(r["n"] for r in rows):
        raise HoiError(f"{dataset}: nothing could be evaluated (every sample failed)")
    return summary
