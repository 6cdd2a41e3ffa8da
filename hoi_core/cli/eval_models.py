"""``hoi eval ae`` (P-VQ-VAE autoencoding, the paper's Table 1) and ``hoi eval multiview`` (Fig. 5)."""
from __future__ import annotations


def _list(s: str) -> tuple:
    return tuple(x.strip() for x in s.split(",") if x.strip())


def register(sub):
    from hoi_core.cli.main import group
    g = group(sub, "eval", "evaluate reconstructions (Chamfer cm², F-score) under published protocols")
    p = g.add_parser("ae", help="autoencoder table (SVHO Table 1): GT TSDF in, decoded TSDF out",
                     description="Encode each test frame's GT TSDF with the P-VQ-VAE, decode, mesh, and "
                                 "compare with the GT meshes in the hand frame.")
    p.add_argument("--dataset", required=True)
    p.add_argument("--ae-hand", help="hand P-VQ-VAE checkpoint (or an SVHO checkpoint: its hand autoencoder)")
    p.add_argument("--ae-object", help="object P-VQ-VAE checkpoint (or an SVHO checkpoint)")
    p.add_argument("--out", required=True, help="folder for ae.md, ae.csv, ae.json")
    p.add_argument("--split", default="test", help="split to evaluate ('all' for every frame)")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--res", type=int, default=None, help="output grid resolution (default: the input's)")
    p.add_argument("--samples", type=int, default=30000, help="surface samples per mesh (protocol: 30000)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_ae)
    p = g.add_parser("multiview", help="SVHO with 1..8 random views, repeated; mean ± std (SVHO Fig. 5)",
                     description="For 1..max-views views chosen at random per sample, repeated --repeats "
                                 "times: hand CD, F@1mm, F@5mm and object CD, F@5mm, F@10mm.")
    p.add_argument("--dataset", required=True)
    p.add_argument("--checkpoint", required=True, help="SVHO checkpoint")
    p.add_argument("--out", required=True, help="folder for multiview.{md,csv,json,png}")
    p.add_argument("--repeats", type=int, default=6)
    p.add_argument("--max-views", type=int, default=8)
    p.add_argument("--views", default=None, metavar="1,2,4,8",
                   help="evaluate only these view counts (default: 1 … --max-views)")
    p.add_argument("--fusion", default="mean,confidence,mask", help="comma-separated fusions to compare")
    p.add_argument("--align", default="gf,hand-frame", help="comma-separated alignments")
    p.add_argument("--split", default="test", help="split to evaluate ('all' for every frame)")
    p.add_argument("--max-frames", type=int, default=None)
    p.add_argument("--res", type=int, default=None, help="output grid resolution")
    p.add_argument("--samples", type=int, default=30000, help="surface samples per mesh (protocol: 30000)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=cmd_multiview)


def cmd_ae(args) -> int:
    from hoi_core.infer.evaluation import eval_ae
    eval_ae(args.dataset, args.out, args.ae_hand, args.ae_object, None if args.split == "all" else args.split,
            args.max_frames, args.res, "near", args.samples, args.seed)
    return 0


def cmd_multiview(args) -> int:
    from hoi_core.infer.evaluation import eval_multiview
    eval_multiview(args.dataset, args.checkpoint, args.out, args.repeats, args.max_views, _list(args.fusion),
                   _list(args.align), None if args.split == "all" else args.split, args.max_frames, args.res,
                   args.samples, args.seed, view_counts=_counts(args.views))
    return 0


def _counts(spec):
    if not spec:
        return None
    try:
        return [int(x) for x in spec.split(",") if x.strip()]
    except ValueError:
        from hoi_core.errors import InputError
        raise InputError(f"--views {spec!r}: expected comma-separated integers, e.g. 1,2,4,8") from None
