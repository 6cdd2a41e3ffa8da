"""Object from ground-truth masks: the occlusion-aware visual hull (and the hull resolver) vs view count.

The wave-2 probe (/shared/reference/wave2-design.md §0, §1.3) as a script: per frame of each dataset,
the renderer's ``mask.png`` labels (ground truth), the ground-truth hand's depth per view (ray cast
from ``meshes/hand.ply``) and its interior stand in for the segmenter and the fitted hand. For 2 / 4 / 8
views (random subsets, ``--repeats`` per frame, seeded as ``hoi eval multiview`` draws them), the object
is reconstructed by

* ``hull``: :func:`hoi_core.estimate.hull.occlusion_hull` with the default (robust) rule, at ``--res``;
* ``hull strict``: the same, any free view carves (:func:`~hoi_core.estimate.hull.strict_params`);
* ``naive hull``: object mask only (every other pixel free, no hand depth), strict;
* with ``--resolver CKPT``: ``hull 64³`` (the resolver's input), ``hull 64³ + resolver`` (raw output)
  and ``+ resolver + carve`` (:func:`hoi_core.models.resolver.carve`, the hull's free space removed);

and scored by :func:`hoi_core.eval.metrics.evaluate_pair` (object only, ``align="hand-frame"``, 30k
samples): F@5mm, F@10mm, Chamfer cm² (mean and median). A reconstruction with no surface is a failure,
counted and left out of the means (as ``summarize`` does). The floor row meshes the ground-truth TSDF
on the same grid. Timings are per frame, one core.

    .venv/bin/python bench/hull_probe.py data/estimate_test_categories_clutter data/estimate_test_categories_clean \
        [--view-counts 2,4,8] [--repeats 3] [--res 96] [--resolver runs/resolver_cpu/model.safetensors] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from hoi_core.data.reader import Dataset  # noqa: E402
from hoi_core.estimate.hull import HullParams, occlusion_hull, strict_params  # noqa: E402
from hoi_core.estimate.raycast import Raycaster  # noqa: E402
from hoi_core.eval.metrics import evaluate_pair  # noqa: E402
from hoi_core.geometry.grid import DEFAULT_TRUNC, hand_grid  # noqa: E402
from hoi_core.geometry.marching import grid_to_mesh  # noqa: E402
from hoi_core.geometry.sdf import mesh_to_tsdf  # noqa: E402


class Timer:
    def __init__(self):
        self.t: dict = {}

    def add(self, name, dt):
        self.t.setdefault(name, []).append(dt)

    def run(self, name, fn, *a, **kw):
        t0 = time.perf_counter()
        r = fn(*a, **kw)
        self.add(name, time.perf_counter() - t0)
        return r


def frame_inputs(fr, res: int, timer: Timer, with64: bool) -> dict:
    """GT labels, cameras, GT hand depth, hand interior/TSDF and the GT object in the hand frame."""
    hTw = np.linalg.inv(fr.wTh)
    hv_w, hf = fr.hand_mesh()
    hv_w = hv_w.astype(np.float64)
    hv_h = hv_w @ hTw[:3, :3].T + hTw[:3, 3]
    ov, of = fr.object_mesh("hand")
    cams = [dict(K=v.K, cTw=v.cTw, width=v.size[0], height=v.size[1]) for v in fr.views]

    def depth_maps():
        rc = Raycaster([(hv_w, hf, 1)])
        return [rc.render(c["K"], c["cTw"], c["width"], c["height"])[1] for c in cams]

    hand_depth = timer.run("hand depth (all views)", depth_maps)
    labels = [np.asarray(v.mask) for v in fr.views]
    g = hand_grid(res)
    hand_tsdf = timer.run(f"hand TSDF {res}³", mesh_to_tsdf, hv_h, hf, g, DEFAULT_TRUNC)
    out = {"cams": cams, "labels": labels, "hand_depth": hand_depth, "hand_inside": hand_tsdf < 0,
           "gt": (np.asarray(ov, np.float64), of), "wTh": fr.wTh}
    if with64:
        g64 = hand_grid(64)
        t64 = hand_tsdf if res == 64 else timer.run("hand TSDF 64³", mesh_to_tsdf, hv_h, hf, g64, DEFAULT_TRUNC)
        out["hand_tsdf64"] = t64
    return out


def parse_rule(text: str):
    """'NAME [KEY=VALUE ...]' → (label, NAME, HullParams overrides, mesh kwargs)."""
    parts = text.split()
    if not parts or parts[0] not in ("hull", "strict", "naive"):
        raise SystemExit(f"--rule {text!r}: NAME must be hull, strict or naive")
    kw, mkw = {}, {}
    for p in parts[1:]:
        k, _, v = p.partition("=")
        val = json.loads(v) if v not in ("nearest", "bilinear") else v
        if k == "smooth":
            mkw["smooth"] = float(val)
        elif k == "largest":
            mkw["largest_component"] = bool(val)
        else:
            kw[k] = val
    label = {"hull": "hull", "strict": "hull strict", "naive": "naive hull"}[parts[0]]
    if len(parts) > 1:
        label += " (" + " ".join(parts[1:]) + ")"
    return label, parts[0], kw, mkw


def hull_params(base: str, kw: dict) -> HullParams:
    if base == "hull":
        return HullParams(**kw)
    if base == "strict":
        return strict_params(**kw)
    return strict_params(**{"keep_components": False, **kw})


def score(mesh, gt, n, seed):
    r = evaluate_pair(pred_object=mesh if (mesh is not None and mesh.ok) else None, gt_object=gt,
                      parts=("object",), align="hand-frame", n=n, seed=seed)
    o = r["object"]
    if o is None:
        return None
    return {"f5": o["fscore"]["5mm"], "f10": o["fscore"]["10mm"], "cd": o["chamfer_cm2"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("datasets", nargs="+")
    ap.add_argument("--view-counts", dest="views", default="2,4,8", help="view counts to evaluate")
    ap.add_argument("--repeats", type=int, default=3, help="random view subsets per frame and view count (< all views)")
    ap.add_argument("--res", type=int, default=96)
    ap.add_argument("--rule", action="append", metavar="'NAME [KEY=VALUE ...]'",
                    help="a hull rule row (repeatable; default: hull, strict, naive). NAME is hull (defaults), "
                         "strict or naive; KEY=VALUE set HullParams fields, or smooth=<voxels> / largest=1 for "
                         "the meshing, e.g. --rule 'hull support_weight=0.17' --rule 'strict smooth=1'")
    ap.add_argument("--resolver", help="resolver checkpoint: adds the 64³ hull, resolver and carve rows")
    ap.add_argument("--tile", type=int, default=-1,
                    help="resolver inference: -1 whole grid in one pass (default), 0 tiles of the training crop, T tiles of T³")
    ap.add_argument("--split", default="all", help="frames of this split (default all)")
    ap.add_argument("--max-frames", type=int, default=0)
    ap.add_argument("--n-samples", type=int, default=30000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-floor", action="store_true", help="skip the GT-TSDF floor row")
    ap.add_argument("--json", help="write every per-frame record here")
    args = ap.parse_args(argv)

    import torch

    torch.set_num_threads(1)
    counts = [int(v) for v in args.views.split(",")]
    rules = [parse_rule(r) for r in (args.rule or ["hull", "strict", "naive"])]
    model = None
    if args.resolver:
        from hoi_core.models.resolver import Resolver

        model, _ = Resolver.load(args.resolver)
    grid = hand_grid(args.res)
    records = []
    timer = Timer()
    for ds_path in args.datasets:
        ds = Dataset(ds_path)
        ids = ds.ids if args.split == "all" else ds.split(args.split)
        if args.max_frames:
            ids = ids[:args.max_frames]
        if not ids:
            print(f"{ds_path}: no frames", file=sys.stderr)
            continue
        name = Path(ds_path).name
        for fi, fid in enumerate(ids):
            fr = ds.frame(fid)
            inp = frame_inputs(fr, args.res, timer, model is not None)
            nv = len(inp["cams"])
            rng = np.random.default_rng([args.seed, fi])
            if not args.no_floor:
                s = timer.run(f"GT TSDF {args.res}³", mesh_to_tsdf, inp["gt"][0], inp["gt"][1], grid, DEFAULT_TRUNC)
                m = grid_to_mesh(s, grid)
                records.append({"dataset": name, "frame": fid, "views": nv, "method": f"GT TSDF {args.res}³ (floor)",
                                "metrics": score(m, inp["gt"], args.n_samples, args.seed)})
            for v in counts:
                if v > nv:
                    continue
                reps = 1 if v == nv else args.repeats
                for r in range(reps):
                    sub = sorted(rng.choice(nv, size=v, replace=False).tolist())
                    views = [dict(inp["cams"][i], labels=inp["labels"][i]) for i in sub]
                    hd = [inp["hand_depth"][i] for i in sub]
                    for label, base, kw, mkw in rules:
                        if base == "naive":
                            vw_ = [dict(vw, labels=np.where(vw["labels"] == 2, 2, 0).astype(np.uint8)) for vw in views]
                            hd_, hin_ = None, None
                        else:
                            vw_, hd_, hin_ = views, hd, inp["hand_inside"]
                        h = timer.run(f"{label} {args.res}³ ({v} views)", occlusion_hull, vw_, inp["wTh"], grid,
                                      hd_, hin_, hull_params(base, kw))
                        m = timer.run(f"mesh {args.res}³", h.mesh, **mkw)
                        records.append({"dataset": name, "frame": fid, "views": v, "subset": sub, "method": label,
                                        "metrics": score(m, inp["gt"], args.n_samples, args.seed)})
                    if model is not None:
                        from hoi_core.models.resolver import carve, resolve

                        g64 = hand_grid(64)
                        hin = inp["hand_tsdf64"] < 0
                        h64 = timer.run(f"hull 64³ ({v} views)", occlusion_hull, views, inp["wTh"], g64, hd, hin,
                                        HullParams())
                        s = timer.run("resolver 64³", resolve, model, h64, inp["hand_tsdf64"],
                                      None if args.tile < 0 else args.tile)
                        sc = timer.run("carve 64³", carve, s, h64)
                        for mname, mesh in (("hull 64³", h64.mesh()), ("hull 64³ + resolver", grid_to_mesh(s, g64)),
                                            ("hull 64³ + resolver + carve", grid_to_mesh(sc, g64))):
                            records.append({"dataset": name, "frame": fid, "views": v, "subset": sub, "method": mname,
                                            "metrics": score(mesh, inp["gt"], args.n_samples, args.seed)})
            print(f"{name} {fid}: done ({fi + 1}/{len(ids)})", file=sys.stderr, flush=True)

    # ---- table ------------------------------------------------------------------------------
    print("\nObject from ground-truth masks + ground-truth hand depth/interior; hand-frame alignment, "
          f"{args.n_samples} samples; mean over frames × view subsets (failures = no surface, left out).\n")
    methods = list(dict.fromkeys(r["method"] for r in records))
    dsn = list(dict.fromkeys(r["dataset"] for r in records))
    print("| dataset | method | views | F@5mm | F@10mm | CD cm² | CD median | n | failed |")
    print("|---|---|---|---|---|---|---|---|---|")
    for d in dsn:
        for mth in methods:
            vs = sorted(set(r["views"] for r in records if r["dataset"] == d and r["method"] == mth))
            for v in vs:
                rs = [r for r in records if r["dataset"] == d and r["method"] == mth and r["views"] == v]
                ok = [r["metrics"] for r in rs if r["metrics"]]
                if ok:
                    f5 = np.mean([o["f5"] for o in ok])
                    f10 = np.mean([o["f10"] for o in ok])
                    cd = np.mean([o["cd"] for o in ok])
                    cdm = np.median([o["cd"] for o in ok])
                    print(f"| {d} | {mth} | {v} | {f5:.3f} | {f10:.3f} | {cd:.2f} | {cdm:.2f} | {len(rs)} | {len(rs) - len(ok)} |")
                else:
                    print(f"| {d} | {mth} | {v} | – | – | – | – | {len(rs)} | {len(rs)} |")
    print("\nTimings (seconds per call, one core):\n")
    print("| stage | calls | mean s | median s |")
    print("|---|---|---|---|")
    for k, ts in timer.t.items():
        print(f"| {k} | {len(ts)} | {np.mean(ts):.3f} | {np.median(ts):.3f} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"args": vars(args), "records": records, "timings": timer.t}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
