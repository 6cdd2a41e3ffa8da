"""What the G-HOP prior adds to the image-only reconstruction at few views (issue 14 item 6; docs/ghop.md).

For each frame of a rendered held-out set and each view count v (default 2 and 4, where the hull is loose),
``--repeats`` random view subsets (seeded) go through the image-only route (shipped 2D networks, triangulation,
hand fit, occlusion-aware hull). Rows, all in the estimated hand frame without alignment (the "hand-frame" rows
of ``hoi eval multiview``) and in the world frame without alignment (the "world" rows: the object's shape and
place as the views give them, whatever the wrist estimate), 30 000 samples by default:

* ``route (hull 96³)`` — the project's default object, the baseline;
* ``hull 64³`` — the same hull on the prior's 64³ grid, the refinement's start;
* ``hull 64³ + prior`` — :func:`hoi_core.prior.guided.refine`: the object TSDF and θ refined with the prior's
  score (category given, as G-HOP's text prompt), the hull's free space kept empty.

Hand MPJPE (mm, world, no alignment) is reported before and after the refinement of θ.

    .venv/bin/python bench/ghop_reconstruct.py --dataset data/estimate_test_categories_clutter \
        [--view-counts 2,4] [--repeats 2] [--max-frames 6] [--steps 60] [--samples 30000] [--json out.json]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", required=True)
    ap.add_argument("--split", default="test")
    ap.add_argument("--view-counts", default="2,4")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--max-frames", type=int, default=None)
    ap.add_argument("--steps", type=int, default=60)
    ap.add_argument("--prior", default=None, help="G-HOP checkpoint (default: the shipped one)")
    ap.add_argument("--unconditional", action="store_true", help="do not give the prior the frame's category")
    ap.add_argument("--samples", type=int, default=30000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)

    import torch
    torch.set_num_threads(a.threads)
    from hoi_core.data.format import ANNOTATIONS_JSON
    from hoi_core.data.frames import list_frames, read_json
    from hoi_core.eval.estimate import _gt, _mesh, _metrics, _to_world
    from hoi_core.geometry.marching import grid_to_mesh
    from hoi_core.infer.image_only import (Estimator, HandNotFound, estimate, load_image_views, object_from_views,
                                           predict_2d)
    from hoi_core.objects import CATEGORIES
    from hoi_core.prior.guided import GuidedSettings, refine
    from hoi_core.prior.sample import load_prior

    counts = [int(x) for x in a.view_counts.split(",")]
    frames = list_frames(a.dataset, a.split)[: a.max_frames]
    if not frames:
        raise SystemExit(f"{a.dataset}: no frames in split {a.split!r}")
    est = Estimator.load(need_resolver=False)
    model, _ = load_prior(a.prior)
    model.eval()
    hand = model.hand_model()
    st = GuidedSettings(steps=a.steps)
    rng = np.random.default_rng(a.seed)
    rows: dict = {}       # (name, v) -> list of dicts
    fails = 0
    t_all = time.perf_counter()
    for fi, frame in enumerate(frames):
        gt = _gt(frame)
        cat = read_json(frame / ANNOTATIONS_JSON, "annotations").get("object", {}).get("category")
        cat = None if a.unconditional or cat not in CATEGORIES else cat
        vdata = load_image_views(frame, None)
        p2d = predict_2d(est, vdata)
        for v in counts:
            for r in range(a.repeats):
                subset = sorted(rng.choice(len(vdata), size=v, replace=False).tolist())
                try:
                    res = estimate(est, vdata, p2d, subset, object_mode="hull")
                except HandNotFound:
                    fails += 1
                    continue
                fit, wTh = res["fit"], res["wTh"]
                vs = [vdata[i] for i in subset]
                h64 = object_from_views(est, vs, [p2d.probs[i] for i in subset], fit, wTh, "hull", hull_res=64)
                hull = h64["hull"]
                tsdf0 = hull.tsdf(model.cfg.trunc)
                th0 = _hand_pose_of(fit, hand)
                out = refine(model, tsdf0, hull, th0, fit.betas, category=cat, settings=st, seed=a.seed + fi)
                meshes = {"route (hull 96³)": _mesh(res["stages"]["hull"]),
                          "hull 64³": _mesh(grid_to_mesh(tsdf0, hull.grid)),
                          "hull 64³ + prior": _mesh(grid_to_mesh(out["tsdf"], hull.grid))}
                j_before = fit.joints_w
                j_after = _joints_w(hand, out["hand_pose"], fit.betas, wTh)
                j_check = _joints_w(hand, th0, fit.betas, wTh)
                for name, m in meshes.items():
                    mets = _metrics({"hand": res["hand"], "object": m}, {"object": _to_world(m, wTh)}, gt,
                                    ("hand-frame", "world"), a.samples, a.seed + fi, parts=("object",))
                    met, mw = mets["hand-frame"], mets["world"]
                    j = j_after if name.endswith("prior") else j_before
                    rows.setdefault((name, v), []).append({
                        "object_fscore@5mm": met[4], "object_fscore@10mm": met[5], "object_chamfer_cm2": met[3],
                        "world_object_fscore@5mm": mw[4], "world_object_fscore@10mm": mw[5],
                        "world_object_chamfer_cm2": mw[3],
                        "hand_mpjpe_mm": float(np.linalg.norm(j - gt["joints_w"], axis=-1).mean() * 1000),
                        "seconds": out["seconds"] if name.endswith("prior") else float("nan"),
                        "joint_consistency_mm": float(np.linalg.norm(j_check - j_before, axis=-1).max() * 1000),
                        "prior_loss_before": out["losses_init"]["prior_obj"] + out["losses_init"]["prior_hand"],
                        "prior_loss_after": out["losses"]["prior_obj"] + out["losses"]["prior_hand"]})
                print(f"frame {frame.name} v={v} r={r} cat={cat}: " + ", ".join(
                    f"{n}: F10 {rows[(n, v)][-1]['object_fscore@10mm']:.3f}" for n in meshes)
                    + f"; prior loss {out['losses_init']['prior_obj'] + out['losses_init']['prior_hand']:.4f} → "
                      f"{out['losses']['prior_obj'] + out['losses']['prior_hand']:.4f}; {out['seconds']:.1f} s",
                      flush=True)
    print(f"\n{len(frames)} frames of {a.dataset} (split {a.split}), {a.repeats} subsets per view count, "
          f"{fails} hand-not-found failures, {time.perf_counter() - t_all:.0f} s; category given: "
          f"{not a.unconditional}; {a.steps} refinement steps\n")
    print("| object | views | hand frame: F@5mm | F@10mm | CD cm² | world: F@5mm | F@10mm | CD cm² | hand MPJPE mm "
          "| s/refinement | n |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    summary = []
    for (name, v), rs in sorted(rows.items(), key=lambda kv: (kv[0][1], kv[0][0])):
        m = {k: float(np.mean([x[k] for x in rs])) for k in rs[0]}     # NaN seconds stay NaN
        summary.append({"row": name, "views": v, "n": len(rs), **m})
        sec = "—" if np.isnan(m["seconds"]) else f"{m['seconds']:.1f}"
        print(f"| {name} | {v} | {m['object_fscore@5mm']:.3f} | {m['object_fscore@10mm']:.3f} | "
              f"{m['object_chamfer_cm2']:.2f} | {m['world_object_fscore@5mm']:.3f} | "
              f"{m['world_object_fscore@10mm']:.3f} | {m['world_object_chamfer_cm2']:.2f} | "
              f"{m['hand_mpjpe_mm']:.2f} | {sec} | {len(rs)} |")
    cons = max((x["joint_consistency_mm"] for rs in rows.values() for x in rs), default=float("nan"))
    print(f"\n(check: the prior's hand model posed by the fit's θ reproduces the fit's joints to {cons:.3f} mm)")
    if a.json:
        with open(a.json, "w") as f:
            json.dump({"rows": summary, "frames": [str(f) for f in frames], "args": vars(a)}, f, indent=1)
    return 0


def _hand_pose_of(fit, hand) -> np.ndarray:
    """The fit's 45-D articulation in the convention of the prior's hand model (the built-in right hand)."""
    if fit.side != "right":
        raise SystemExit("bench/ghop_reconstruct.py: right hands only (the prior's hand channels)")
    return np.asarray(fit.hand_pose, np.float64).reshape(45)


def _joints_w(hand, hand_pose, betas, wTh) -> np.ndarray:
    import torch
    with torch.no_grad():
        hp = torch.as_tensor(np.asarray(hand_pose).reshape(1, 45), dtype=hand.template.dtype)
        be = torch.as_tensor(np.asarray(betas).reshape(1, -1), dtype=hand.template.dtype)
        J = hand.keypoints(hp, be)[1][0].double().numpy()
    return J @ wTh[:3, :3].T + wTh[:3, 3]


if __name__ == "__main__":
    sys.exit(main())
