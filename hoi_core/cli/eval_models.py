"""``hoi eval ae`` (P-VQ-VAE autoencoding, the paper's Table 1), ``hoi eval multiview`` (Fig. 5) and
``hoi eval ihoi`` (the iHOI protocol)."""
from __future__ import annotations

from hoi_core.cli.args import grid_res, non_negative_int, positive_int, renamed_option


def _list(s: str) -> tuple:
    return tuple(x.strip() for x in s.split(",") if x.strip())


def register(sub):
    from hoi_core.cli import jsonout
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
    p.add_argument("--max-frames", type=positive_int, default=None)
    p.add_argument("--res", type=grid_res, default=None,
                   help="output grid resolution, a multiple of 8 in 16..256 (default: the input's)")
    p.add_argument("--samples", type=positive_int, default=30000, help="surface samples per mesh (protocol: 30000)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    jsonout.add(p)
    p.set_defaults(func=cmd_ae)
    p = g.add_parser("multiview", help="1..8 random views, repeated; mean ± std (SVHO Fig. 5): image-only route and SVHO",
                     description="For 1..max-views views chosen at random per sample, repeated --repeats "
                                 "times: hand CD, F@1mm, F@5mm, MPJPE, MPVPE and object CD, F@5mm, F@10mm, for the "
                                 "image-only route and SVHO (--method), with the estimated or annotated wrist "
                                 "(--wrist). `--method svho --wrist gt` alone is SVHO's own protocol with its "
                                 "fusion comparison (--fusion).")
    p.add_argument("--dataset", required=True)
    p.add_argument("--method", default="image-only,svho", help="comma-separated: image-only, svho (default both)")
    p.add_argument("--wrist", default="estimate", help="comma-separated: estimate (from the images), gt (annotated)")
    p.add_argument("--checkpoint", default=None, help="SVHO checkpoint (default: the shipped svho_cpu)")
    p.add_argument("--segmenter", default=None, help="segmenter checkpoint (default: shipped)")
    p.add_argument("--keypoints", default=None, help="keypoint checkpoint (default: shipped)")
    p.add_argument("--resolver", default=None, help="hull resolver checkpoint (default: shipped)")
    p.add_argument("--no-ablation", action="store_true", help="image-only: skip the object-stage ablation rows")
    p.add_argument("--oracle-2d", type=float, default=None, metavar="SIGMA_PX",
                   help="ablation: replace the 2D networks by the annotations (rendered masks, joints2d + "
                        "SIGMA_PX Gaussian noise) — the upper bound of the geometric stages")
    p.add_argument("--out", required=True, help="folder for multiview.{md,csv,json,png}")
    p.add_argument("--repeats", type=positive_int, default=6)
    p.add_argument("--max-views", type=positive_int, default=8)
    renamed_option(p, "--view-counts", "--views", default=None, metavar="1,2,4,8",
                   help="evaluate only these view counts (default: 1 … --max-views)")
    p.add_argument("--fusion", default="mean,confidence,mask",
                   help="svho with --wrist gt: comma-separated fusions to compare")
    p.add_argument("--align", default=None,
                   help="comma-separated alignments: gf, hand-frame, world (default: all three; svho --wrist gt: gf,hand-frame)")
    p.add_argument("--split", default="test", help="split to evaluate ('all' for every frame)")
    p.add_argument("--max-frames", type=positive_int, default=None)
    p.add_argument("--res", type=grid_res, default=None, help="output grid resolution, a multiple of 8 in 16..256")
    p.add_argument("--samples", type=positive_int, default=30000, help="surface samples per mesh (protocol: 30000)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    jsonout.add(p)
    p.set_defaults(func=cmd_multiview)
    p = g.add_parser("ihoi", help="iHOI protocol (object in the hand frame, no alignment): hand sources, ablations, SVHO",
                     description="Object CD (cm²), F@5mm, F@10mm in the hand frame without alignment (iHOI) for "
                                 "seeded view subsets of each test frame: every --checkpoint (embedding ablations), "
                                 "every hand source (--hand gt,noisy,estimate: the thesis's Table 4.5), with and "
                                 "without the hull carving (2+ views), SVHO beside them (docs/ihoi.md).")
    p.add_argument("--dataset", required=True)
    p.add_argument("--checkpoint", action="append", metavar="[NAME=]PATH",
                   help="iHOI checkpoint, repeatable for ablations (default: the shipped ihoi_cpu)")
    p.add_argument("--hand", default="gt,noisy,estimate", help="comma-separated hand sources: gt, noisy, estimate")
    renamed_option(p, "--view-counts", "--views", default="1", metavar="1,4,8",
                   help="view counts (default 1: single-view iHOI)")
    p.add_argument("--per-frame", type=positive_int, default=2, help="view subsets per frame and view count (default 2)")
    p.add_argument("--no-svho", action="store_true", help="leave out the SVHO rows")
    p.add_argument("--no-carve", action="store_true", help="leave out the hull-carved rows (2+ views)")
    p.add_argument("--no-refine", action="store_true", help="skip the refinement's penetration columns")
    p.add_argument("--out", required=True, help="folder for ihoi.{md,csv,json}")
    p.add_argument("--split", default="test", help="split to evaluate ('all' for every frame)")
    p.add_argument("--max-frames", type=positive_int, default=None)
    p.add_argument("--res", type=grid_res, default=64, help="SDF grid resolution (default 64, as iHOI)")
    p.add_argument("--samples", type=positive_int, default=24000,
                   help="surface samples per mesh (iHOI protocol: 24000, 2 × NUM_POINTS)")
    p.add_argument("--seed", type=non_negative_int, default=0)
    jsonout.add(p)
    p.set_defaults(func=cmd_ihoi)


def cmd_ae(args) -> int:
    from hoi_core.eval.svho import eval_ae
    s = eval_ae(args.dataset, args.out, args.ae_hand, args.ae_object, None if args.split == "all" else args.split,
                args.max_frames, args.res, "near", args.samples, args.seed)
    _emit(args, "ae", s, ("frames", "columns", "table", "seconds"))
    return 0


def _emit(args, name: str, summary: dict, keys, suffixes=("md", "csv", "json")) -> None:
    """With --json: the files written and the summary's table (``keys`` of what the evaluation returned, the
    object of its NAME.json); the human output is the table the evaluation prints."""
    from pathlib import Path

    from hoi_core.cli import jsonout
    from hoi_core.cli.eval import plain

    if args.json:
        files = [str(Path(args.out) / f"{name}.{s}") for s in suffixes]
        jsonout.emit(args, plain({"out": str(args.out), "files": files, **{k: summary.get(k) for k in keys}}))


def cmd_multiview(args) -> int:
    from hoi_core.errors import InputError
    methods, wrists = _list(args.method), _list(args.wrist)
    split = None if args.split == "all" else args.split
    if args.max_frames is not None and args.max_frames < 1:
        raise InputError(f"--max-frames {args.max_frames}: must be at least 1")
    if args.samples < 1000:
        raise InputError(f"--samples {args.samples}: use at least 1000 (the protocol uses 30000)")
    if methods == ("svho",) and wrists == ("gt",):
        from hoi_core.eval.svho import eval_multiview
        from hoi_core.models.weights import path as shipped
        s = eval_multiview(args.dataset, args.checkpoint or shipped("svho"), args.out, args.repeats, args.max_views,
                           _list(args.fusion), _list(args.align or "gf,hand-frame"), split, args.max_frames, args.res,
                           args.samples, args.seed, view_counts=_counts(args.view_counts))
        _emit(args, "multiview", s, ("frames", "repeats", "columns", "rows", "plot", "checkpoint", "seconds"),
              ("md", "csv", "json") + (("png",) if s.get("plot") else ()))
        return 0
    from hoi_core.eval.estimate import ALIGNS, eval_multiview_estimate
    s = eval_multiview_estimate(args.dataset, args.out, methods, wrists, args.repeats, _counts(args.view_counts),
                                args.max_views, _list(args.align) if args.align else ALIGNS, split, args.max_frames,
                                args.samples, args.seed, svho_checkpoint=args.checkpoint, segmenter=args.segmenter,
                                keypoints=args.keypoints, resolver=args.resolver, ablation=not args.no_ablation,
                                oracle_2d_px=args.oracle_2d)
    _emit(args, "multiview_estimate", s, ("frames", "repeats", "columns", "rows", "models", "seconds"))
    return 0


def _counts(spec):
    if not spec:
        return None
    try:
        return [int(x) for x in spec.split(",") if x.strip()]
    except ValueError:
        from hoi_core.errors import InputError
        raise InputError(f"--view-counts {spec!r}: expected comma-separated integers, e.g. 1,2,4,8") from None


def cmd_ihoi(args) -> int:
    from hoi_core.errors import InputError
    from hoi_core.eval.ihoi import eval_ihoi
    if args.samples < 1000:
        raise InputError(f"--samples {args.samples}: use at least 1000 (the protocol uses 30000)")
    ckpts = {}
    for i, item in enumerate(args.checkpoint or []):
        name, _, path = item.rpartition("=")
        name = name or ("ihoi" if i == 0 else f"ihoi{i}")
        if name in ckpts:
            raise InputError(f"--checkpoint {item}: the name {name!r} is used twice")
        ckpts[name] = path
    s = eval_ihoi(args.dataset, args.out, ckpts or None, _list(args.hand), _counts(args.view_counts) or [1],
                  args.per_frame, None if args.split == "all" else args.split, args.max_frames, not args.no_carve,
                  not args.no_svho, not args.no_refine, args.res, args.samples, args.seed)
    _emit(args, "ihoi", s, ("frames", "per_frame", "columns", "rows", "models", "seconds"))
    return 0
