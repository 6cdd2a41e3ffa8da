"""Build the shipped grasp pose prior ``hoi_core/hand/data/grasp_pose_prior.npz``.

Poses come from the project's own grasp synthesis on procedural objects (the optimisation stage
of :func:`hoi_core.grasp.synthesize.synthesize_grasps`: ``initial_candidates`` -> ``preclose`` ->
``optimise``, right hand, zero betas) — every optimised candidate that touches the object with at
least ``--min-contacts`` contact zones (within 4 mm) and penetrates it by at most
``--max-penetration-mm`` (grid SDF) is kept. The exact quality evaluation and simulation of the
full pipeline cost ~3 s per candidate and are skipped: a pose prior needs hand articulations,
not certified grasps. Optionally, ``--from-dataset DIR`` adds the ``hand.hand_pose`` of the
train-split frames of rendered datasets (left hands mirrored to the right).

Usage::

    python tools/make_pose_prior.py [--objects-per-category 3] [--candidates 12] [--iters 60]
        [--seed 0] [--from-dataset DIR ...] [--no-synthesis] [--out PATH] [--poses-out PATH]

Prints the number of poses and the prior's provenance; both are stored in the npz
(``n_poses``, ``source``).
"""
from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

DEFAULT_OUT = ROOT / "hoi_core" / "hand" / "data" / "grasp_pose_prior.npz"


def synthesised_poses(categories, per_category, n_candidates, iters, seed, min_contacts,
                      max_pen_mm, log=print):
    """(N,45) right-hand poses of the optimised grasp candidates that pass the cheap filter."""
    import torch

    from hoi_core.grasp.proxy import object_points
    from hoi_core.grasp.sdf_grid import ObjectSDF
    from hoi_core.grasp.synthesize import (HandProxy, hand_zones, initial_candidates, optimise,
                                           preclose, reduced_model)
    from hoi_core.hand import HandModel
    from hoi_core.objects import CATEGORIES, sample_object

    torch.set_num_threads(1)
    model = HandModel.builtin("right")
    zones = hand_zones(model)
    sub_model, sub_zones = reduced_model(model, zones)
    proxy = HandProxy(model)
    zidx = [torch.as_tensor(ix) for ix in zones.zones.values()]
    kept, total = [], 0
    for cat in categories:
        for i in range(per_category):
            t0 = time.perf_counter()
            rng = np.random.default_rng([seed, CATEGORIES.index(cat), i])
            obj = sample_object(cat, rng)
            ov, of = obj.vertices, obj.faces
            sdf = ObjectSDF(ov, of)
            go, tr, hp, _nm, nrm, fam = initial_candidates(ov, of, zones, model, n_candidates, rng, "right")
            be = np.zeros((n_candidates, 10))
            tr, hp = preclose(sdf, sub_model, sub_zones, go, tr, hp, be, nrm)
            # the proxy term's seeded object points (hoi grasp's: exactly 1500, deterministic)
            pts = object_points(ov, of, 1500, seed=int(rng.integers(2**31)))
            sup = np.array([1.0 if f == "support" else 0.0 for f in fam])
            res = optimise(sdf, sub_model, sub_zones, go, tr, hp, be, iters=iters, side="right",
                           proxy=proxy, obj_points=pts, support=sup)
            go, tr, hp = res.global_orient, res.transl, res.hand_pose
            with torch.no_grad():
                V = model(global_orient=torch.tensor(go, dtype=torch.float32),
                          hand_pose=torch.tensor(hp, dtype=torch.float32),
                          transl=torch.tensor(tr, dtype=torch.float32)).vertices
                s = sdf(V)
                zmin = torch.stack([s[:, ix].min(1).values for ix in zidx], 1)
                n_contact = (zmin <= 0.004).sum(1).numpy()
                pen_mm = (torch.relu(-s).max(1).values * 1000.0).numpy()
            ok = (n_contact >= min_contacts) & (pen_mm <= max_pen_mm)
            kept.append(hp[ok])
            total += n_candidates
            log(f"{cat} #{i}: kept {int(ok.sum())}/{n_candidates} ({time.perf_counter() - t0:.1f}s)")
    return (np.concatenate(kept) if kept else np.zeros((0, 45))), total


def dataset_poses(root):
    """(N,45) right-hand ``hand.hand_pose`` of the train-split frames of a rendered dataset."""
    from hoi_core.data import format as fmt
    from hoi_core.data.frames import frame_hand
    from hoi_core.data.reader import Dataset
    from hoi_core.hand import limits

    ds = Dataset(root)
    out = []
    for fid in ds.split("train"):
        hand = frame_hand(fmt.frame_dir(ds.root, fid))   # the layer's annotations reader (checked)
        p = hand["hand_pose"]
        out.append(limits.mirror_pose(p) if hand["side"] == "left" else p)
    return np.array(out).reshape(-1, 45)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects-per-category", type=int, default=3)
    ap.add_argument("--candidates", type=int, default=12, help="grasp candidates per object")
    ap.add_argument("--iters", type=int, default=60, help="optimisation steps per candidate batch")
    ap.add_argument("--categories", default="obman", help="'obman' or a comma-separated list")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--min-contacts", type=int, default=3)
    ap.add_argument("--max-penetration-mm", type=float, default=6.0)
    ap.add_argument("--from-dataset", action="append", default=[], metavar="DIR",
                    help="also use hand.hand_pose of DIR's train frames (repeatable)")
    ap.add_argument("--no-synthesis", action="store_true", help="dataset poses only")
    ap.add_argument("--min-std", type=float, default=0.05, help="floor of the per-angle std (rad)")
    ap.add_argument("--shrinkage", type=float, default=None, help="default: Schaefer-Strimmer estimate")
    ap.add_argument("--out", default=str(DEFAULT_OUT))
    ap.add_argument("--poses-out", default=None, help="also save the raw (N,45) poses here (npz)")
    args = ap.parse_args(argv)

    from hoi_core.estimate.handfit import GraspPosePrior
    from hoi_core.objects import OBMAN_CATEGORIES

    cats = OBMAN_CATEGORIES if args.categories == "obman" else tuple(args.categories.split(","))
    parts, sources = [], []
    t0 = time.perf_counter()
    if not args.no_synthesis:
        P, total = synthesised_poses(cats, args.objects_per_category, args.candidates, args.iters,
                                     args.seed, args.min_contacts, args.max_penetration_mm)
        parts.append(P)
        sources.append(f"{len(P)} of {total} grasp-synthesis candidates (hoi_core.grasp.synthesize "
                       f"initial_candidates+preclose+optimise, {args.iters} iters, builtin right hand) on "
                       f"{args.objects_per_category} procedural objects x {len(cats)} categories "
                       f"({','.join(cats)}), seed {args.seed}, kept with >= {args.min_contacts} contact "
                       f"zones within 4 mm and <= {args.max_penetration_mm:g} mm penetration")
    for d in args.from_dataset:
        P = dataset_poses(d)
        parts.append(P)
        sources.append(f"{len(P)} train-split hand poses of dataset {os.path.basename(os.path.abspath(d))}")
    poses = np.concatenate(parts) if parts else np.zeros((0, 45))
    if len(poses) < 2:
        raise SystemExit(f"error: only {len(poses)} poses; nothing to fit")
    source = "; ".join(sources)
    prior = GraspPosePrior.fit(poses, shrinkage=args.shrinkage, min_std=args.min_std, source=source)
    prior.save(args.out)
    if args.poses_out:
        np.savez_compressed(args.poses_out, poses=poses, source=np.str_(source))
    print(f"{len(poses)} poses, shrinkage {prior.shrinkage:.3f}, {time.perf_counter() - t0:.0f}s -> {args.out}")
    print(f"source: {source}")
    print(f"size: {os.path.getsize(args.out)} bytes")


if __name__ == "__main__":
    main()
