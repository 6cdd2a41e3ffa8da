"""``hoi eval meshes``: reconstruction metrics (Chamfer cm², F-score) under the published protocols.

The ``eval`` group is shared: other modules add ``hoi eval multiview`` / ``hoi eval ae`` to it.
"""
from __future__ import annotations

from hoi_core.cli.args import non_negative_int, positive_int

import json
import sys
from pathlib import Path


def register(sub) -> None:
    from hoi_core.cli.main import group

    g = group(sub, "eval", "evaluate reconstructions (Chamfer cm², F-score) under published protocols")
    p = g.add_parser(
        "meshes", help="compare predicted and ground-truth meshes (one pair or two folders of results)",
        description="Compare predicted meshes with ground truth. PRED and GT are two mesh files "
                    "(.npz/.ply/.obj...), two result folders (result.json), or two folders of result "
                    "folders matched by name. Chamfer = mean squared NN distance GT->pred + pred->GT "
                    "in cm^2 on N area-weighted samples; F-score at 1/5 mm (hand) and 5/10 mm (object). "
                    "Failed or missing meshes are counted in 'failures', never dropped silently.")
    p.add_argument("--pred", required=True, help="predicted mesh file, result folder, or folder of them")
    p.add_argument("--gt", required=True, help="ground-truth mesh file, result folder, or folder of them")
    p.add_argument("--part", choices=("hand", "object", "both"), default=None,
                   help="which part to evaluate (default: both for result folders; required for files)")
    p.add_argument("--align", choices=("gf", "hand-frame"), default="gf",
                   help="gf: scale+translation ICP of pred hand to GT hand, applied to the object "
                        "(gSDF/AlignSDF); hand-frame: no alignment (iHOI). Default gf.")
    p.add_argument("--samples", type=positive_int, default=30_000, help="surface samples per mesh (default 30000)")
    p.add_argument("--seed", type=non_negative_int, default=0, help="sampling seed (default 0)")
    p.add_argument("--interaction", action="store_true",
                   help="also report penetration depth, intersection volume and contact (result folders)")
    p.add_argument("--out", default=None, help="write the JSON here (a CSV with one row per sample "
                                               "is written beside it for folders); default: print")
    p.add_argument("--csv", default=None, help="CSV path (default: --out with .csv)")
    from hoi_core.cli import jsonout
    jsonout.add(p)
    p.set_defaults(func=run_meshes)


def run_meshes(args) -> int:
    from hoi_core.errors import InputError
    from hoi_core.eval.evaluate import evaluate_paths, write_csv

    if args.samples < 100:
        raise InputError(f"--samples must be at least 100, got {args.samples}")
    pred, gt = Path(args.pred), Path(args.gt)
    part = args.part
    if part is None:
        if pred.is_file() or gt.is_file():
            raise InputError("--part: two mesh files are one part; say --part hand or --part object")
        part = "both"
    res = evaluate_paths(pred, gt, part=part, align=args.align, n=args.samples, seed=args.seed,
                         interaction=args.interaction)
    text = json.dumps(res, indent=2)
    csv_path = None
    if args.out:
        out = Path(args.out)
        if out.parent and not out.parent.exists():
            raise InputError(f"--out {out}: folder {out.parent} does not exist")
        from hoi_core import atomic

        atomic.write_text(out, text + "\n")       # nothing half-written, no temporary left behind
        if res["mode"] == "folders" or args.csv:
            csv_path = write_csv(res, args.csv or out.with_suffix(".csv"))
    else:
        if not args.json:
            print(text)
        if args.csv:
            csv_path = write_csv(res, args.csv)
    n_fail = len(res.get("failures", []))
    if n_fail:
        print(f"{n_fail} failure(s): " + "; ".join(
            f"{f.get('id', 'pair')}/{f['part']}: {f['reason']}" for f in res["failures"][:5]),
            file=sys.stderr)
    # exit 1 when nothing could be evaluated (a pair that failed; folders where every part failed), as
    # `hoi dataset check` does for problems: a script must not read an empty table as success
    n_parts = 2 if part == "both" else 1
    nothing = n_fail and (res["mode"] == "pair" or n_fail >= res.get("n", 0) * n_parts)
    from hoi_core.cli import jsonout
    # the headline figures (the per-sample rows of folders are in --out and the CSV)
    jsonout.emit(args, plain({k: v for k, v in res.items() if k != "samples"}
                             | {"out": args.out, "csv": None if csv_path is None else str(csv_path)}))
    return 1 if nothing else 0


def plain(obj):
    """``obj`` for a ``--json`` summary: NaN and infinities as null (strict JSON), numpy scalars and arrays
    as numbers and lists, tuples as lists."""
    import math

    if isinstance(obj, dict):
        return {k: plain(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [plain(v) for v in obj]
    if hasattr(obj, "tolist") and not isinstance(obj, (str, bytes)):
        return plain(obj.tolist())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj
