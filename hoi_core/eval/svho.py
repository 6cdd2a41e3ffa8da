"""Model evaluations: ``hoi eval ae`` (the paper's Table 1) and ``hoi eval multiview`` (its Fig. 5).

Metrics come from :mod:`hoi_core.eval.metrics` only (Chamfer in cm², F-scores at mm thresholds; hand
F@1mm, F@5mm; object F@5mm, F@10mm). Ground truth: the frame's ``meshes/hand.ply`` and
``meshes/object.ply`` (world frame) brought into the hand frame with ``wTh``.

Multi-view protocol (SVHO §4.4.2): for v = 1 … max_views, per sample a random subset of v views is drawn,
``repeats`` times (a seeded generator); for each repeat the metrics are averaged over samples, and the
table gives mean ± std over the repeats, per fusion and per alignment (``gf``: hand-driven scale +
translation ICP applied to both parts; ``hand-frame``: no alignment).
"""
from __future__ import annotations

import csv
import json
import time
from pathlib import Path

import numpy as np

from hoi_core.errors import InputError
from hoi_core.data import format as fmt
from hoi_core.data.frames import frame_wTh, list_frames, load_sdf, mesh_path, read_json, sdf_name

PARTS = ("hand", "object")
METRIC_COLUMNS = [("hand", "chamfer_cm2"), ("hand", "1mm"), ("hand", "5mm"),
                  ("object", "chamfer_cm2"), ("object", "5mm"), ("object", "10mm")]
COLUMN_NAMES = ["hand_chamfer_cm2", "hand_fscore@1mm", "hand_fscore@5mm",
                "object_chamfer_cm2", "object_fscore@5mm", "object_fscore@10mm"]
PAPER_TABLE1 = [0.015, 0.798, 0.999, 0.437, 0.822, 0.953]


def hand_mesh_absent(frame: Path) -> bool:
    """True for a frame whose annotations say it has no hand mesh (``hand.mesh`` null: a real dataset
    imported without the user's MANO file, docs/real-datasets.md); its hand-mesh metrics are skipped."""
    try:
        hand = read_json(Path(frame) / fmt.ANNOTATIONS_JSON, "annotations").get("hand", {})
    except (InputError, AttributeError):
        return False
    return isinstance(hand, dict) and "mesh" in hand and hand["mesh"] is None


def note_hand_mesh_absent(frames, dataset, quiet: bool = False) -> None:
    """Say once that frames without a GT hand mesh have their hand-mesh metrics skipped."""
    if not quiet and any(hand_mesh_absent(f) for f in frames):
        print(f"note: {dataset} has frames without a ground-truth hand mesh (a real dataset imported without a MANO "
              "file): their hand Chamfer/F-scores, MPVPE and the gf alignment are skipped (shown as —); MPJPE and the "
              "object metrics (hand-frame, world) still run. Import with mano=MANO_RIGHT.pkl for them.", flush=True)


def gt_meshes_h(frame: Path) -> dict:
    """Ground-truth meshes in the hand frame; ``"hand"`` is None when :func:`hand_mesh_absent`."""
    from hoi_core.result import read_ply
    wTh = frame_wTh(frame)
    hTw = np.linalg.inv(wTh)
    out = {}
    for p in PARTS:
        path = mesh_path(frame, p)
        if not path.is_file() and p == "hand" and hand_mesh_absent(frame):
            out[p] = None
            continue
        if not path.is_file():
            raise InputError(f"{path}: missing (ground-truth {p} mesh)")
        m = read_ply(path).transformed(hTw)
        out[p] = (m.vertices.astype(np.float64), m.faces.astype(np.int64))
    return out


def _mesh_tuple(m):
    return (m.vertices, m.faces) if m is not None and m.ok else None


def _metric_row(rec: dict) -> list:
    row = []
    for part, key in METRIC_COLUMNS:
        r = rec.get(part)
        if r is None:
            row.append(np.nan)
        elif key == "chamfer_cm2":
            row.append(r["chamfer_cm2"])
        else:
            row.append(r["fscore"].get(key, np.nan))
    return row


def _eval(pred: dict, gt: dict, align: str, n: int, seed: int) -> dict:
    from hoi_core.eval.metrics import evaluate_pair
    return evaluate_pair(pred.get("hand"), gt["hand"], pred.get("object"), gt["object"],
                         align=align, n=n, seed=seed)


def _fmt(m, s=None, digits=3):
    if m is None or not np.isfinite(m):
        return "—"
    return f"{m:.{digits}f}" if s is None else f"{m:.{digits}f} ± {s:.{digits}f}"


# ---------------------------------------------------------------------------------------------
# hoi eval ae

def eval_ae(dataset, out, ae_hand=None, ae_object=None, split: str | None = "test", max_frames: int | None = None,
            res: int | None = None, decode: str = "near", n_samples: int = 30000, seed: int = 0,
            quiet: bool = False) -> dict:
    import torch

    from hoi_core.geometry.grid import GridSpec
    from hoi_core.geometry.marching import grid_to_mesh
    from hoi_core.models.checkpoint import load_init_ae

    if ae_hand is None and ae_object is None:
        raise InputError("hoi eval ae needs --ae-hand and/or --ae-object")
    aes = {}
    for part, path in (("hand", ae_hand), ("object", ae_object)):
        if path:
            aes[part] = load_init_ae(path, part).eval()   # a P-VQ-VAE or an SVHO checkpoint
    ae_res = {a.cfg.res for a in aes.values()}
    if len(ae_res) != 1:
        raise InputError("--ae-hand and --ae-object have different resolutions")
    in_res = ae_res.pop()
    frames = [f for f in list_frames(dataset, split) if (f / sdf_name(in_res)).is_file()]
    if max_frames:
        frames = frames[:max_frames]
    if not frames:
        raise InputError(f"--dataset {dataset}: no frame with {sdf_name(in_res)} in split {split!r}")
    rows = {"P-VQ-VAE": [], "GT TSDF (marching cubes, no AE)": []}
    t0 = time.perf_counter()
    for fi, frame in enumerate(frames):
        gt = gt_meshes_h(frame)
        pred, floor = {}, {}
        for part, ae in aes.items():
            tsdf = load_sdf(frame, in_res, part)
            g_in = GridSpec(in_res, tuple(ae.cfg.grid_center), ae.cfg.grid_side, "h")
            floor[part] = _mesh_tuple(grid_to_mesh(tsdf, g_in))
            with torch.inference_mode():
                idx = ae.encode_indices(torch.from_numpy(tsdf)[None])
                r = int(res or in_res)
                dec = ae.decode_grid(ae.codes_from_indices(idx)[0], r, mode=decode).numpy()
            pred[part] = _mesh_tuple(grid_to_mesh(dec, GridSpec(r, tuple(ae.cfg.grid_center), ae.cfg.grid_side, "h")))
        for name, meshes in (("P-VQ-VAE", pred), ("GT TSDF (marching cubes, no AE)", floor)):
            rec = _eval(meshes, gt, "hand-frame", n_samples, seed + fi)
            row = _metric_row(rec)
            for j, (part, _) in enumerate(METRIC_COLUMNS):
                if part not in aes:
                    row[j] = np.nan
            rows[name].append(row)
        if not quiet:
            print(f"[{fi + 1}/{len(frames)}] {frame.name}", flush=True)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    table = {k: np.nanmean(np.array(v, dtype=float), axis=0).tolist() if v else None for k, v in rows.items()}
    lines = ["| model | " + " | ".join(COLUMN_NAMES) + " |", "|---" * (len(COLUMN_NAMES) + 1) + "|"]
    for k, v in table.items():
        lines.append(f"| {k} | " + " | ".join(_fmt(x) for x in v) + " |")
    lines.append("| paper Table 1 (ObMan, 128³) | " + " | ".join(_fmt(x) for x in PAPER_TABLE1) + " |")
    md = "\n".join(lines) + "\n"
    header = (f"P-VQ-VAE autoencoding, {len(frames)} frames of {dataset} (split {split}), input {in_res}³, "
              f"output {int(res or in_res)}³, alignment hand-frame, {n_samples} surface samples.\n\n")
    from hoi_core import atomic
    from hoi_core.atomic import write_text as atomic_write_text
    atomic_write_text(out / "ae.md", header + md)
    with atomic.open_write(out / "ae.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["model"] + COLUMN_NAMES)
        for k, v in table.items():
            w.writerow([k] + [f"{x:.6g}" for x in v])
        w.writerow(["paper Table 1 (ObMan)"] + PAPER_TABLE1)
    summary = {"frames": len(frames), "table": table, "columns": COLUMN_NAMES, "seconds": time.perf_counter() - t0}
    atomic_write_text(out / "ae.json", json.dumps(summary, indent=1, allow_nan=True))
    if not quiet:
        print(header + md)
    return summary


# ---------------------------------------------------------------------------------------------
# hoi eval multiview

def eval_multiview(dataset, checkpoint, out, repeats: int = 6, max_views: int = 8, fusions=("mean",),
                   aligns=("gf", "hand-frame"), split: str | None = "test", max_frames: int | None = None,
                   res: int | None = None, n_samples: int = 30000, seed: int = 0, quiet: bool = False,
                   view_counts=None) -> dict:
    """``view_counts``: evaluate only these numbers of views (e.g. (1, 2, 4, 8)); default 1 … max_views."""
    from hoi_core.infer.reconstruct import load_frame_views, predict_views, reconstruct_from_predictions
    from hoi_core.models.svho import FUSIONS, SVHO
    from hoi_core.data.frames import view_names

    for f in fusions:
        if f not in FUSIONS:
            raise InputError(f"--fusion {f!r}: choose from {', '.join(FUSIONS)}")
    for a in aligns:
        if a not in ("gf", "hand-frame"):
            raise InputError(f"--align {a!r}: choose gf or hand-frame")
    if repeats < 1 or max_views < 1:
        raise InputError("--repeats and --max-views must be positive")
    counts = sorted(set(int(v) for v in view_counts)) if view_counts else list(range(1, max_views + 1))
    if not counts or counts[0] < 1:
        raise InputError(f"--views {view_counts}: view counts must be positive integers")
    model, meta = SVHO.load(checkpoint)
    from hoi_core.data.real import resolve_dataset      # KIND:PATH (DexYCB, HO-3D, ObMan): imported once
    dataset, split = resolve_dataset(dataset, split, limit=max_frames, quiet=quiet)
    frames = list_frames(dataset, split)
    if max_frames:
        frames = frames[:max_frames]
    if not frames:
        raise InputError(f"--dataset {dataset}: no frames in split {split!r}")
    note_hand_mesh_absent(frames, dataset, quiet)
    rng = np.random.default_rng(seed)
    # records[(fusion, align, v)][repeat] -> list of metric rows (one per frame)
    records: dict = {}
    t0 = time.perf_counter()
    n_views_avail = None
    for fi, frame in enumerate(frames):
        names = view_names(frame)
        n_views_avail = len(names) if n_views_avail is None else min(n_views_avail, len(names))
        vdata, wTh = load_frame_views(frame, names)
        pred = predict_views(model, vdata, wTh)
        gt = gt_meshes_h(frame)
        cache: dict = {}
        for v in [c for c in counts if c <= len(names)]:
            for r in range(repeats):
                subset = sorted(rng.choice(len(names), size=v, replace=False).tolist())
                for fusion in fusions:
                    rec = reconstruct_from_predictions(model, pred, subset, fusion, res, "near")
                    key = tuple(rec["parts"][p]["indices"].numpy().tobytes() for p in PARTS)
                    meshes = {p: _mesh_tuple(rec["parts"][p]["mesh"]) for p in PARTS}
                    for align in aligns:
                        ck = (key, align)
                        if ck not in cache:
                            cache[ck] = _metric_row(_eval(meshes, gt, align, n_samples, seed + fi))
                        records.setdefault((fusion, align, v), {}).setdefault(r, []).append(cache[ck])
        if not quiet:
            print(f"[{fi + 1}/{len(frames)}] {frame.name}: {len(names)} views, "
                  f"{time.perf_counter() - t0:.0f} s", flush=True)
    # aggregate: mean over frames per repeat, then mean ± std over repeats
    rows = []
    import warnings
    for (fusion, align, v), reps in sorted(records.items()):
        with warnings.catch_warnings():      # all-NaN columns (e.g. no GT hand mesh) are "—", not warnings
            warnings.simplefilter("ignore", RuntimeWarning)
            per_rep = np.array([np.nanmean(np.array(x, dtype=float), axis=0) for x in reps.values()])
            rows.append({"fusion": fusion, "align": align, "views": v,
                         "mean": np.nanmean(per_rep, 0).tolist(), "std": np.nanstd(per_rep, 0).tolist(),
                         "frames": len(next(iter(reps.values())))})
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    from hoi_core import atomic
    from hoi_core.atomic import write_text as atomic_write_text
    with atomic.open_write(out / "multiview.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["fusion", "align", "views", "frames"] + [f"{c}_{s}" for c in COLUMN_NAMES for s in ("mean", "std")])
        for r in rows:
            w.writerow([r["fusion"], r["align"], r["views"], r["frames"]]
                       + [f"{x:.6g}" for pair in zip(r["mean"], r["std"]) for x in pair])
    md = [f"SVHO multi-view evaluation: {len(frames)} frames of {dataset} (split {split}), {repeats} repeats "
          f"of random view subsets per view count, mean ± std over repeats; checkpoint {checkpoint}.", ""]
    for align in aligns:
        md += [f"### alignment `{align}`", "",
               "| fusion | views | " + " | ".join(COLUMN_NAMES) + " |", "|---" * (len(COLUMN_NAMES) + 2) + "|"]
        for r in rows:
            if r["align"] == align:
                md.append(f"| {r['fusion']} | {r['views']} | "
                          + " | ".join(_fmt(m, s) for m, s in zip(r["mean"], r["std"])) + " |")
        md.append("")
    atomic_write_text(out / "multiview.md", "\n".join(md))
    plot = plot_multiview(rows, out / "multiview.png", aligns, fusions)
    summary = {"frames": len(frames), "repeats": repeats, "rows": rows, "columns": COLUMN_NAMES,
               "plot": str(plot) if plot else None, "seconds": time.perf_counter() - t0,
               "checkpoint": str(checkpoint), "seed": seed}
    atomic_write_text(out / "multiview.json", json.dumps(summary, indent=1, allow_nan=True))
    if not quiet:
        print("\n".join(md))
    return summary


def plot_multiview(rows, path: Path, aligns, fusions):
    """Fig. 5-like plot: F-scores vs number of views (hand left, object right), one line per fusion."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(aligns), 2, figsize=(10, 3.6 * len(aligns)), squeeze=False)
    for ai, align in enumerate(aligns):
        for pi, (part, cols) in enumerate((("hand", (1, 2)), ("object", (4, 5)))):
            ax = axes[ai, pi]
            for fusion in fusions:
                rr = sorted((r for r in rows if r["align"] == align and r["fusion"] == fusion), key=lambda r: r["views"])
                if not rr:
                    continue
                x = [r["views"] for r in rr]
                for c in cols:
                    m = np.array([r["mean"][c] for r in rr])
                    s = np.array([r["std"][c] for r in rr])
                    ax.errorbar(x, m, yerr=s, marker="o", capsize=3,
                                label=f"{fusion} {COLUMN_NAMES[c].split('_')[-1]}")
            ax.set_title(f"({'ab'[pi]}) {part} reconstruction — align {align}")
            ax.set_xlabel("number of views")
            ax.set_xticks(sorted({r["views"] for r in rows}))
            ax.set_ylabel("F-score")
            ax.grid(alpha=0.3)
            ax.legend(fontsize=7)
    fig.tight_layout()
    from hoi_core import atomic

    try:
        atomic.write_with(path, lambda tmp: fig.savefig(tmp, dpi=110, format="png"))
    finally:
        plt.close(fig)
    return path
