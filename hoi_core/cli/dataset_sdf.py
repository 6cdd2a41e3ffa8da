"""``hoi dataset sdf DIR --res 64``: hand and object TSDFs in the hand-frame grid for every frame.

Writes ``frames/<id>/sdf_<res>.npz`` (arrays ``hand``, ``object`` (R,R,R) float32, negative inside,
clipped to ±trunc, plus grid metadata), atomically; frames already done are skipped.
"""
from __future__ import annotations

import sys


def register(sub) -> None:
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
    p.set_defaults(func=run_sdf)


def run_sdf(args) -> int:
    from hoi_core.geometry.dataset_sdf import process_dataset

    rep = process_dataset(args.dir, res=args.res, trunc=args.trunc, sign=args.sign,
                          overwrite=args.overwrite, progress=True)
    print(f"sdf_{args.res}: {rep['done']} written, {rep['skipped']} already done, "
          f"{len(rep['failed'])} failed (of {rep['frames']} frames)")
    for fid, reason in rep["failed"][:20]:
        print(f"  failed {fid}: {reason}", file=sys.stderr)
    return 1 if rep["failed"] else 0
