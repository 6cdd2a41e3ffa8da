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
    from hoi_core.cli import jsonout
    jsonout.add(p)
    p.set_defaults(func=run)


def run(args) -> int:
    from hoi_core.data.merge import merge_datasets

    from hoi_core.cli import jsonout

    rep = merge_datasets(args.sources, args.out)
    jsonout.emit(args, {"out": rep.out_dir, "frames_added": rep.frames_added, "frames_present": rep.frames_present,
                        "plans_added": rep.plans_added, "textures_added": rep.textures_added,
                        "grasp_entries_added": rep.grasp_entries_added, "rendered": rep.rendered,
                        "job_frames": rep.job_frames}, rep.summary())
    return 0
