"""``hoi result ...``: result folders (docs/result-format.md).

- ``hoi result from-frame FRAME_DIR --out RESULT_DIR``: a rendered frame's ground truth as a result,
  so a dataset can be inspected in Blender (File > Import > Hand-Object Result) before any model exists.
- ``hoi result check RESULT_DIR``: validate a result folder.
"""
from __future__ import annotations

from hoi_core.cli.main import group


def register(sub) -> None:
    g = group(sub, "result", "result folders: export a frame's ground truth, validate")
    p = g.add_parser("from-frame", help="export a rendered frame's ground truth as a result folder")
    p.add_argument("frame_dir", metavar="FRAME_DIR", help="a frame folder, e.g. DIR/frames/000000")
    p.add_argument("--out", required=True, metavar="RESULT_DIR", help="result folder to write")
    p.add_argument("--overwrite", action="store_true", help="replace RESULT_DIR if it is not empty")
    p.set_defaults(func=from_frame)
    p = g.add_parser("check", help="validate a result folder")
    p.add_argument("result_dir", metavar="RESULT_DIR")
    p.set_defaults(func=check)


def from_frame(args) -> int:
    from hoi_core import result

    r = result.from_frame(args.frame_dir)
    out = result.write_result(r, args.out, overwrite=args.overwrite)
    nh, no = len(r.hand.vertices), len(r.object.vertices)
    print(f"wrote {out} (frame {r.id}: hand {nh} vertices, object {no} vertices, {len(r.views)} views)")
    return 0


def check(args) -> int:
    from hoi_core import result

    r = result.read_result(args.result_dir)
    parts = [p for p in ("hand", "object") if getattr(r, p) is not None]
    print(f"ok: {args.result_dir} (id {r.id}; {', '.join(parts)}; {len(r.views)} views; "
          f"{len(r.per_view)} per-view reconstructions)")
    return 0
