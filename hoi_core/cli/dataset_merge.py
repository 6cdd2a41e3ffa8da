"""``hoi dataset merge SRC [SRC ...] --out DST``: join per-node copies of one job's folder."""
from __future__ import annotations


def register(sub) -> None:
    from hoi_core.cli.main import group

    g = group(sub, "dataset", "rendered datasets: validate, compute SDF grids")
    p = g.add_parser("merge", help="join copies of one job's folder (per-node Ray output, shards) into one dataset",
                     description="Copy the complete frames, planned frames, textures and grasp-library entries "
                                 "of each SRC (folders of the same job, e.g. each node's --out) into DST and "
                                 "rewrite its plan.json and index.jsonl. A frame in several sources must be "
                                 "identical; a conflict stops the merge before anything is written. "
                                 "Rerunning completes an interrupted merge. See docs/scale.md.")
    p.add_argument("sources", nargs="+", metavar="SRC", help="job folders to merge")
    p.add_argument("--out", required=True, metavar="DST", help="the merged folder (new, or a copy of the same job)")
    p.set_defaults(func=run)


def run(args) -> int:
    from hoi_core.data.merge import merge_datasets

    rep = merge_datasets(args.sources, args.out)
    print(rep.summary())
    return 0
