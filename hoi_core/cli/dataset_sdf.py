"""``hoi dataset sdf DIR --res 64``: hand and object TSDFs in the hand-frame grid for every frame;
``hoi dataset sdf-bank``: synthetic TSDF pairs for autoencoder training (hoi_core.train.sdf_bank);
``hoi dataset sdf-samples``: exact object SDF samples per frame (iHOI's targets, hoi_core.data.sdf_samples).

Writes ``frames/<id>/sdf_<res>.npz`` (arrays ``hand``, ``object`` (R,R,R) float32, negative inside,
clipped to ±trunc, plus grid metadata), atomically; frames already done are skipped.
"""
from __future__ import annotations

from hoi_core.cli.args import non_negative_int, positive_int

import sys


def register(sub) -> None:
    from hoi_core.cli import jsonout
    from hoi_core.cli.main import group

    g = group(sub, "dataset", "inspect and post-process rendered datasets")
    p = g.add_parser("sdf", help="compute hand/object TSDF grids in the hand frame for every frame",
                     description="For every frame in DIR/frames, load meshes/{hand,object}.ply (world "
                                 "frame) and wTh from annotations.json, map them to the hand frame and "
                                 "write frames/<id>/sdf_<res>.npz. Frames already done are skipped; "
                                 "failed frames are counted and listed.")
    p.add_argument("dir", help="dataset folder (with frames/)")
    p.add_argument("--res", type=int, default=64, help="grid resolution (default 64; 32/64/128 used)")
    p.add_argument("--trunc", type=float, default=None, help="truncation in metres (default 0.02)")
    p.add_argument("--sign", choices=("auto", "parity", "winding"), default="auto",
                   help="inside test (default auto: ray parity if watertight, else winding number)")
    p.add_argument("--overwrite", action="store_true", help="recompute frames that already have the file")
    jsonout.add(p)
    p.set_defaults(func=run_sdf)

    p = g.add_parser("sdf-samples", help="exact object SDF samples per frame in the hand frame (iHOI targets)",
                     description="For every frame in DIR/frames, sample N points around the object (95 % in the "
                                 "2 cm band around its surface, 5 % uniform on the hand grid), compute their exact "
                                 "signed distances to meshes/object.ply in the hand frame and write "
                                 "frames/<id>/sdf_samples_<N>.npz (hoi_core/data/sdf_samples.py). Frames "
                                 "already done are skipped; failed frames are counted and listed.")
    p.add_argument("dir", help="dataset folder (with frames/)")
    p.add_argument("--n", type=positive_int, default=20000, help="samples per frame (default 20000)")
    p.add_argument("--split", default="all", help="only frames of this split (default all)")
    p.add_argument("--overwrite", action="store_true", help="recompute frames that already have the file")
    jsonout.add(p)
    p.set_defaults(func=run_samples)

    p = g.add_parser("sdf-bank", help="synthetic hand/object TSDFs for autoencoder training (no rendering)",
                     description="Write N hand/object TSDF pairs in the hand-frame grid, each from a seeded "
                                 "perturbation of a training frame's grasp (hand pose + noise or a pose drawn "
                                 "inside the joint limits, random shape, a new procedural object placed where "
                                 "the template's object was). The folder reads like a dataset for "
                                 "`hoi train ae --dataset`. Resumable; see hoi_core/train/sdf_bank.py.")
    p.add_argument("--out", required=True, help="bank folder (bank.json, index.jsonl, frames/<id>/sdf_<res>.npz)")
    p.add_argument("--templates", action="append", required=True, metavar="DATASET",
                   help="rendered dataset whose training frames supply grasps (repeatable)")
    p.add_argument("--n", type=positive_int, required=True, help="number of samples")
    p.add_argument("--res", type=int, default=64, help="grid resolution (default 64)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    p.add_argument("--categories", default="", help="comma-separated object categories (default: the ObMan ones)")
    p.add_argument("--template-split", default="train", help="split of the template frames (default train)")
    p.add_argument("--shard", default="0/1", metavar="i/n", help="write only samples with index %% n == i")
    p.add_argument("--no-progress", action="store_true")
    jsonout.add(p)
    p.set_defaults(func=run_bank)


def run_sdf(args) -> int:
    from hoi_core.data.sdf import process_dataset

    rep = process_dataset(args.dir, res=args.res, trunc=args.trunc, sign=args.sign,
                          overwrite=args.overwrite, progress=True)
    _emit(args, rep, args.dir, f"sdf_{args.res}")
    for fid, reason in rep["failed"][:20]:
        print(f"  failed {fid}: {reason}", file=sys.stderr)
    return 1 if rep["failed"] else 0


def run_samples(args) -> int:
    from hoi_core.data.sdf_samples import process_dataset
    from hoi_core.data.frames import list_frames

    rep = process_dataset(list_frames(args.dir, None if args.split == "all" else args.split), n=args.n,
                          overwrite=args.overwrite, progress=True)
    _emit(args, rep, args.dir, f"sdf_samples_{args.n}")
    for fid, reason in rep["failed"][:20]:
        print(f"  failed {fid}: {reason}", file=sys.stderr)
    return 1 if rep["failed"] else 0


def run_bank(args) -> int:
    from hoi_core.scene.plan import parse_shard
    from hoi_core.train.sdf_bank import BankSettings, build_bank

    k, m = parse_shard(args.shard)
    cats = tuple(c.strip() for c in args.categories.split(",") if c.strip())
    st = BankSettings(res=args.res, categories=cats, template_split=args.template_split,
                      templates=tuple(args.templates))
    rep = build_bank(args.out, args.n, seed=args.seed, settings=st, shard=(k, m), progress=not args.no_progress)
    from hoi_core.cli import jsonout
    jsonout.emit(args, {"out": str(args.out), "written": rep["written"], "skipped": rep["skipped"],
                        "failed": len(rep["failed"]),
                        "failures": [{"id": sid, "reason": str(reason)} for sid, reason in rep["failed"]],
                        "shard": [k, m], "n": rep["n"]},
                 f"sdf bank: {rep['written']} written, {rep['skipped']} already done, {len(rep['failed'])} failed "
                 f"(shard {k}/{m} of {rep['n']} samples)")
    for sid, reason in rep["failed"][:20]:
        print(f"  failed {sid}: {reason}", file=sys.stderr)
    return 1 if rep["failed"] else 0


def _emit(args, rep: dict, out, name: str) -> None:
    """The per-frame jobs' summary: written, already done, failed (of the frames), or its --json object."""
    from hoi_core.cli import jsonout

    jsonout.emit(args, {"out": str(out), "file": f"{name}.npz", "written": rep["done"], "skipped": rep["skipped"],
                        "failed": len(rep["failed"]), "frames": rep["frames"],
                        "failures": [{"id": fid, "reason": str(reason)} for fid, reason in rep["failed"]]},
                 f"{name}: {rep['done']} written, {rep['skipped']} already done, "
                 f"{len(rep['failed'])} failed (of {rep['frames']} frames)")
