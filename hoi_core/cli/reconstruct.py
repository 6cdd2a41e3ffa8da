"""``hoi reconstruct FRAME_DIR --views 0,2,5 --checkpoint CKPT --out RESULT_DIR`` (SVHO, multi-view)."""
from __future__ import annotations


def register(sub):
    p = sub.add_parser("reconstruct", help="reconstruct hand and object from some views of a frame (SVHO)",
                       description="Multi-view SVHO reconstruction of a dataset frame into a Result folder "
                                   "(hand/object meshes in the hand and world frames, views, timings).")
    p.add_argument("frame", metavar="FRAME_DIR", help="a frame folder: DIR/frames/000000")
    p.add_argument("--checkpoint", required=True, help="SVHO checkpoint (.safetensors from `hoi train svho`)")
    p.add_argument("--out", required=True, help="result folder to write")
    p.add_argument("--views", default=None, help="comma-separated views, e.g. 0,2,5 (default: all)")
    p.add_argument("--fusion", default="mean", help="mean (paper Eq. 3), confidence, mask")
    p.add_argument("--res", type=int, default=None, help="output grid resolution (default: the autoencoder's)")
    p.add_argument("--decode", default="near", help="near (coarse-to-fine near the surface) or dense")
    p.add_argument("--per-view", action="store_true", help="also store each view's own reconstruction")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")
    p.set_defaults(func=cmd_reconstruct)


def cmd_reconstruct(args) -> int:
    from hoi_core.infer.reconstruct import reconstruct_frame
    from hoi_core.result import write_result

    result, _ = reconstruct_frame(args.frame, args.checkpoint, views=args.views, fusion=args.fusion,
                                  res=args.res, decode=args.decode, per_view=args.per_view)
    out = write_result(result, args.out, overwrite=args.overwrite)
    parts = []
    for p in ("hand", "object"):
        m = getattr(result, p)
        parts.append(f"{p} {len(m.faces)} faces" if m is not None else f"{p} none ({result.source.get(p + '_missing')})")
    print(f"{out}: {', '.join(parts)}; views {result.source['views_used']}; "
          f"{result.timings['total_s']:.2f} s")
    return 0
