"""``hoi reconstruct FRAME_DIR [--views 0,2,5] [--out RESULT_DIR]``.

Default: the image-only route (docs/estimate.md) — only ``views/<vv>/rgb.png`` and ``camera.json`` are
read; hand by keypoints, triangulation and model fitting, object by the occlusion-aware hull and the
learned resolver, with the shipped models. ``--method svho`` (or ``--wrist gt`` alone) runs the SVHO
model under its own protocol: crops around the frame's *annotated* wrist pose.
"""
from __future__ import annotations

from pathlib import Path

from hoi_core.cli.args import grid_res, positive_int


def register(sub):
    p = sub.add_parser("reconstruct", help="reconstruct hand and object from the calibrated views of a frame",
                       description="Reconstruct hand and object into a Result folder (hand/object meshes in the "
                                   "hand and world frames, fitted hand parameters, views, timings). Default: from "
                                   "images and cameras alone (views/<vv>/rgb.png + camera.json).")
    p.add_argument("frame", metavar="FRAME_DIR", help="a frame folder holding views/<vv>/rgb.png and camera.json")
    p.add_argument("--out", default=None, help="result folder to write (default ./result-<FRAME_DIR name>)")
    p.add_argument("--views", default=None, help="comma-separated views, e.g. 0,2,5 (default: all)")
    p.add_argument("--method", default=None, choices=["image-only", "svho", "ihoi"],
                   help="image-only (default), svho (the SVHO code classifier) or ihoi (object SDF conditioned "
                        "on the fitted hand; works from 1 view, docs/ihoi.md)")
    p.add_argument("--wrist", default="estimate", choices=["estimate", "gt"],
                   help="estimate (default: from the images) or gt (the frame's annotated wTh: SVHO's protocol; "
                        "implies --method svho unless --method is given)")
    p.add_argument("--object", default=None, dest="object_mode",
                   help="image-only object stage: hull, resolver (default) or resolver+svho")
    p.add_argument("--prior", nargs="?", const="", default=None, metavar="CKPT",
                   help="image-only: refine the object and the hand's articulation with the G-HOP prior (the "
                        "shipped one, or CKPT; right hands; docs/ghop.md — measured: no gain yet at 2-4 views)")
    p.add_argument("--prior-category", default=None, metavar="NAME",
                   help="--prior: the object's category (default: unconditional)")
    p.add_argument("--prior-steps", type=positive_int, default=None, help="--prior: refinement steps (default 40)")
    p.add_argument("--segmenter", default=None, help="segmenter checkpoint (default: shipped)")
    p.add_argument("--keypoints", default=None, help="keypoint checkpoint (default: shipped)")
    p.add_argument("--resolver", default=None, help="hull resolver checkpoint (default: shipped)")
    p.add_argument("--checkpoint", default=None,
                   help="SVHO checkpoint (--method svho/image-only; default: the shipped svho_cpu) or iHOI checkpoint "
                        "(--method ihoi; default: the shipped ihoi_cpu)")
    p.add_argument("--carve", action="store_true",
                   help="ihoi: carve the SDF by the views' occlusion-aware hull (2+ views; off by default: with the "
                        "shipped segmenter's masks it lowers the measured F-score, docs/ihoi.md)")
    p.add_argument("--no-refine", action="store_true", help="ihoi: skip the hand refinement against the object SDF")
    p.add_argument("--side", default=None, choices=["right", "left"], help="hand side (default: scene.json, else right)")
    p.add_argument("--fusion", default="mean", help="svho: mean (paper Eq. 3), confidence, mask")
    p.add_argument("--res", type=grid_res, default=None,
                   help="svho: output grid resolution, a multiple of 8 in 16..256 (default: the autoencoder's)")
    p.add_argument("--decode", default="near", help="svho: near (coarse-to-fine near the surface) or dense")
    p.add_argument("--per-view", action="store_true", help="svho: also store each view's own reconstruction")
    p.add_argument("--texture", action="store_true",
                   help="UV-unwrap hand and object and bake colour textures from the views (docs/texture.md)")
    p.add_argument("--texture-size", type=int, default=1024, help="texture size in texels (default 1024)")
    p.add_argument("--overwrite", action="store_true", help="replace a non-empty --out")
    from hoi_core.cli import jsonout
    jsonout.add(p)
    p.set_defaults(func=cmd_reconstruct)


def cmd_reconstruct(args) -> int:
    from hoi_core.errors import InputError
    from hoi_core.result import write_result

    from hoi_core import progress as progress_lines

    method = args.method or ("svho" if args.wrist == "gt" else "image-only")
    steps = 3 if args.texture else 2   # reconstruct, (texture,) write
    out = args.out or f"result-{Path(args.frame).resolve().name}"
    if args.texture:   # before minutes of reconstruction
        from hoi_core.texture.atlas import check_size
        check_size(args.texture_size, "--texture-size")
    if method != "ihoi" and (args.carve or args.no_refine):
        raise InputError("--carve and --no-refine apply to --method ihoi only")
    prior = None
    if args.prior is not None:
        if method != "image-only":
            raise InputError("--prior applies to the image-only route (the default --method) only")
        if args.prior and not Path(args.prior).is_file():                 # before minutes of work
            raise InputError(f"--prior {args.prior}: no such checkpoint file")
        if args.prior_category is not None:
            from hoi_core.prior.sample import category_index
            category_index(args.prior_category)          # a bad name fails before minutes of work
        prior = {"checkpoint": args.prior or None, "category": args.prior_category}
        if args.prior_steps is not None:
            prior["steps"] = args.prior_steps
    elif args.prior_category is not None or args.prior_steps is not None:
        raise InputError("--prior-category and --prior-steps need --prior")
    progress_lines.emit("reconstruct", 0, steps, method=method)
    if method == "ihoi":
        from hoi_core.infer.ihoi import reconstruct_ihoi
        if args.object_mode or args.per_view or args.decode != "near" or args.fusion != "mean":
            raise InputError("--object, --per-view, --decode and --fusion do not apply to --method ihoi")
        result, details = reconstruct_ihoi(args.frame, views=args.views, checkpoint=args.checkpoint, wrist=args.wrist,
                                           side=args.side, carve=args.carve, refine=not args.no_refine,
                                           res=args.res or 64, segmenter=args.segmenter, keypoints=args.keypoints)
    elif method == "svho":
        from hoi_core.infer.reconstruct import reconstruct_frame
        from hoi_core.models.weights import path as shipped
        if args.wrist != "gt":
            raise InputError("--method svho needs the annotated wrist (--wrist gt); SVHO with an estimated wrist "
                             "is evaluated by `hoi eval multiview --method svho --wrist estimate`")
        if args.object_mode:
            raise InputError("--object applies to --method image-only only")
        result, details = reconstruct_frame(args.frame, args.checkpoint or shipped("svho"), views=args.views,
                                      fusion=args.fusion, res=args.res, decode=args.decode, per_view=args.per_view)
    else:
        from hoi_core.infer.image_only import DEFAULT_OBJECT_MODE, reconstruct_image_only
        if args.per_view or args.res is not None or args.decode != "near" or args.fusion != "mean":
            raise InputError("--per-view, --res, --decode and --fusion apply to --method svho only")
        result, details = reconstruct_image_only(args.frame, views=args.views, object_mode=args.object_mode or DEFAULT_OBJECT_MODE,
                                           wrist=args.wrist, side=args.side, segmenter=args.segmenter,
                                           keypoints=args.keypoints, resolver=args.resolver, svho=args.checkpoint,
                                           prior=prior)
    progress_lines.emit("reconstruct", 1, steps, method=method, step="reconstructed")
    if args.texture:
        from hoi_core.texture.bake import texture_result
        result, tstats, _ = texture_result(result, size=args.texture_size, masks=_masks(details, result))
        progress_lines.emit("reconstruct", 2, steps, method=method, step="textured")
    out = write_result(result, out, overwrite=args.overwrite)
    progress_lines.emit("reconstruct", steps, steps, method=method, step="written")
    parts = []
    for p in ("hand", "object"):
        m = getattr(result, p)
        parts.append(f"{p} {len(m.faces)} faces" if m is not None else f"{p} none ({result.source.get(p + '_missing')})")
    if args.json:
        from hoi_core.cli import jsonout
        summary = {"out": str(out), "method": method, "views": result.source["views_used"],
                   "timings": result.timings}
        for p in ("hand", "object"):
            m = getattr(result, p)
            summary[p] = ({"vertices": len(m.vertices), "faces": len(m.faces)} if m is not None
                          else {"missing": result.source.get(p + "_missing")})
        if args.texture:
            summary["textures"] = {p: {"seen_fraction": s.seen_fraction} for p, s in tstats.items()}
        jsonout.emit(args, summary)
        return 0
    print(f"{out}: {method}, {', '.join(parts)}; views {result.source['views_used']}; "
          f"{result.timings['total_s']:.2f} s")
    if args.texture:
        print("textures: " + ", ".join(f"{p} {s.seen_fraction:.0%} of texels seen" for p, s in tstats.items())
              + f"; unwrap {result.timings['texture_unwrap_s']:.2f} s, bake {result.timings['texture_bake_s']:.2f} s")
    return 0


def _masks(details, result) -> dict | None:
    """The 2D segmentation per view (hand, object) to narrow the bake (image-only, iHOI); None for SVHO."""
    p2d = details.get("views2d") if isinstance(details, dict) else None
    if p2d is None:
        return None
    from hoi_core.models.segmenter import CLASS_NAMES

    out = {}
    # the views the 2D networks ran on (iHOI's result may leave out a view whose camera misses the grid)
    for v, probs in zip(details.get("views") or result.views, p2d.probs):
        lab = probs.argmax(-1)
        out[v.name] = {"hand": lab == CLASS_NAMES.index("hand"), "object": lab == CLASS_NAMES.index("object")}
    return out
