"""``hoi dataset check DIR``: validate a rendered dataset; every problem is printed with its code."""
from __future__ import annotations

from hoi_core.cli.args import positive_int


def register(sub) -> None:
    from hoi_core.cli.main import group

    g = group(sub, "dataset", "rendered datasets: validate, compute SDF grids")
    p = g.add_parser("check", help="validate a rendered dataset (files, shapes, NaN, labels, cameras)",
                     description="Check every complete frame of DIR against docs/dataset-format.md. "
                                 "Prints one line per problem (code: where: what) and exits 1 when "
                                 "there is any.")
    p.add_argument("dir", help="dataset folder (holds dataset.json and index.jsonl)")
    p.add_argument("--max-frames", type=positive_int, default=None, help="check only the first N indexed frames")
    from hoi_core.cli import jsonout
    jsonout.add(p)
    p.set_defaults(func=run)


def run(args) -> int:
    import os

    from hoi_core.data.check import check_dataset
    from hoi_core.errors import InputError

    if not os.path.isdir(args.dir):
        raise InputError(f"{args.dir}: no such dataset folder")
    problems = check_dataset(args.dir, args.max_frames)
    if problems and problems[0].code == "not-a-dataset":
        raise InputError(str(problems[0]))
    if not args.json:
        for p in problems:
            print(p)
    from hoi_core.data import format as fmt

    # the frames a reader sees (its skipped index lines are reported above, so not logged again)
    n, n_frames = "unreadable", None
    if not any(p.code == "version" and p.where == fmt.DATASET_JSON for p in problems):
        try:
            n_frames = len(fmt.parse_index(os.path.join(args.dir, fmt.INDEX))[0])
            n = f"{n_frames} frame(s)"
        except InputError:
            pass
    from hoi_core.cli import jsonout
    jsonout.emit(args, {"dir": args.dir, "frames": n_frames, "valid": not problems,
                        "problems": [{"code": p.code, "where": p.where, "message": p.message} for p in problems]},
                 f"{args.dir}: {n}, {len(problems)} problem(s)" + ("" if problems else ": valid"))
    return 1 if problems else 0
