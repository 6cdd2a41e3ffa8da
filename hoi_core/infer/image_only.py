"""Reconstruction from calibrated images alone: the project's default ``hoi reconstruct`` route.

Input: a frame folder holding only ``views/<vv>/rgb.png`` and ``views/<vv>/camera.json`` (``K``,
``cTw`` world → OpenCV camera, ``width``, ``height``) — what a calibrated capture has. No mask, depth,
annotation or mesh is read (a rendered dataset frame works too: its other files are ignored).

Stages (docs/estimate.md; each timed in ``Result.timings``):

1. **2D networks** (:mod:`hoi_core.models.segmenter`, :mod:`hoi_core.models.keypoints`): the
   5-class segmenter on every full image (it also *locates* the hand), then the keypoint net on a
   crop around the predicted hand blob: 21 joints with a confidence each.
2. **Triangulation** (:func:`hoi_core.estimate.triangulate.triangulate`): confidence-weighted DLT
   per joint, pair-consensus start and outlier-view rejection.
3. **Hand fit** (:func:`hoi_core.estimate.handfit.fit_hand`): the articulated ``HandModel`` fitted to
   the triangulated joints, the 2D keypoints of every view and the predicted hand silhouettes, with
   the grasp pose prior. Its ``wTh`` is the hand frame of everything after; its mesh is the hand.
4. **Object** (:mod:`hoi_core.estimate.hull`): the occlusion-aware hull on the hand-frame grid from
   the predicted class probabilities and the fitted hand's depth per view, then the learned resolver
   (:mod:`hoi_core.models.resolver`), optionally with the SVHO code prior carved by the hull.

``wrist="gt"`` replaces the estimated hand frame by the annotated ``wTh`` (for comparisons under
SVHO's protocol); the hand is still the fitted model.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hoi_core.errors import HoiError, InputError
from hoi_core.data.frames import ViewData, load_view, view_names
from hoi_core.geometry.transforms import is_rigid

OBJECT_MODES = ("hull", "resolver", "resolver+svho")
DEFAULT_OBJECT_MODE = "hull"   # chosen by measurement, docs/estimate.md


#: the triangulation's outlier threshold adapts to the keypoints' noise: max(6 px, 2 × the median
#: all-view reprojection error) (docs/estimate.md: 8-view joints 36 → 27 mm with the round-4 networks)
TRI_NOISE_SCALE = 2.0
#: the hand fit's silhouette terms with the shipped segmenter's masks: off. Its hand IoU is ~0.43 on unseen
#: objects (a skin-coloured distractor is "hand"), and the silhouette pulled the fitted hand away from the
#: triangulated joints — 8 views: 64 mm MPJPE with it, 29 mm without (docs/estimate.md, round 4). Exact masks
#: (``--oracle-2d``) keep weight 1.
NETWORK_SILHOUETTE_WEIGHT = 0.0


class HandNotFound(HoiError):
    """No view shows a hand the networks can find (the message says what was seen)."""


# ---------------------------------------------------------------------------------------------
# inputs

def check_cameras(views: list[ViewData]) -> None:
    """Clear errors for cameras that cannot describe one calibrated rig: a malformed K, a non-rigid
    cTw, an image whose size disagrees with its camera (checked by ``load_view``), two views with the
    same camera centre and orientation (a duplicated view)."""
    from hoi_core.geometry.camera import check_K
    centres = []
    for v in views:
        where = f"view {v.name} ({Path(v.image_path).parent / 'camera.json'})"
        try:
            check_K(v.K, f"{where}: K")
        except ValueError as e:
            raise InputError(str(e)) from None
        if not is_rigid(v.cTw):
            raise InputError(f"{where}: cTw is not a rigid transform (rotation not orthonormal with det 1, "
                             "or last row not 0 0 0 1); give world → OpenCV camera extrinsics")
        if v.width < 8 or v.height < 8:
            raise InputError(f"{where}: image {v.width}×{v.height} is too small")
        R = v.cTw[:3, :3]
        centres.append((-R.T @ v.cTw[:3, 3], R))
    for i in range(len(views)):
        for j in range(i + 1, len(views)):
            (ci, Ri), (cj, Rj) = centres[i], centres[j]
            if np.linalg.norm(ci - cj) < 1e-3 and np.allclose(Ri, Rj, atol=1e-3):
                raise InputError(f"views {views[i].name} and {views[j].name} have the same camera (centre and "
                                 "orientation): a duplicated view cannot triangulate anything")


def load_image_views(frame, names: list[str] | None = None) -> list[ViewData]:
    """The views of an image-only frame folder (rgb.png + camera.json each), checked."""
    from hoi_core.infer.reconstruct import parse_views
    frame = Path(frame)
    if not frame.is_dir():
        raise InputError(f"FRAME_DIR {frame}: not a folder")
    if not (frame / "views").is_dir():
        raise InputError(f"FRAME_DIR {frame}: no views/ folder (expected views/<vv>/rgb.png and camera.json)")
    names = parse_views(names, frame) if (names is None or isinstance(names, str)) else names
    if not names:
        raise InputError(f"FRAME_DIR {frame}: 0 views")
    views = [load_view(frame, n) for n in names]
    check_cameras(views)
    return views


# ---------------------------------------------------------------------------------------------
# models

@dataclass
class Estimator:
    """The models of the image-only route (shipped ones by default)."""

    segmenter: object
    keypoints: object
    resolver: object | None = None
    svho: object | None = None
    prior: object | None = None
    paths: dict = field(default_factory=dict)
    _hands: dict = field(default_factory=dict)

    @classmethod
    def load(cls, segmenter=None, keypoints=None, resolver=None, svho=None, need_resolver=True,
             need_svho=False) -> "Estimator":
        from hoi_core.estimate.handfit import GraspPosePrior
        from hoi_core.models.keypoints import KeypointNet
        from hoi_core.models.segmenter import Segmenter
        from hoi_core.models.weights import path as shipped
        paths = {"segmenter": Path(segmenter or shipped("segmenter")),
                 "keypoints": Path(keypoints or shipped("keypoints"))}
        seg, _ = Segmenter.load(paths["segmenter"])
        kp, _ = KeypointNet.load(paths["keypoints"])
        res = None
        if need_resolver or resolver:
            from hoi_core.models.resolver import Resolver
            paths["resolver"] = Path(resolver or shipped("resolver"))
            res = Resolver.load(paths["resolver"])[0]
        sv = None
        if need_svho or svho:
            from hoi_core.models.svho import SVHO
            paths["svho"] = Path(svho or shipped("svho"))
            sv = SVHO.load(paths["svho"])[0]
        return cls(seg, kp, res, sv, GraspPosePrior.shipped(), {k: str(v) for k, v in paths.items()})

    def hand_model(self, side: str):
        from hoi_core.hand.model import HandModel
        if side not in self._hands:
            self._hands[side] = HandModel.builtin(side)
        return self._hands[side]


# ---------------------------------------------------------------------------------------------
# stage 1: 2D

@dataclass
class Views2D:
    probs: list            # (H, W, 5) float32 per view
    boxes: list            # (cx, cy, side) or None per view
    uv: np.ndarray         # (V, 21, 2) image pixels (NaN where no hand box)
    conf: np.ndarray       # (V, 21) in [0, 1] (0 where no hand box)
    timings: dict = field(default_factory=dict)
    #: weight of the hand fit's silhouette and coverage terms for these masks (see NETWORK_SILHOUETTE_WEIGHT)
    silhouette_weight: float = NETWORK_SILHOUETTE_WEIGHT


def predict_2d(est: Estimator, views: list[ViewData]) -> Views2D:
    import torch

    from hoi_core.models.keypoints import hand_boxes
    t0 = time.perf_counter()
    with torch.inference_mode():
        probs = est.segmenter.predict([v.image for v in views])
    t1 = time.perf_counter()
    cfg = est.keypoints.cfg
    cands = [hand_boxes(p[..., 1], cfg.box_scale, cfg.min_box_px) for p in probs]
    with torch.inference_mode():
        uv, conf, boxes = est.keypoints.predict_located([v.image for v in views], cands)
    t2 = time.perf_counter()
    return Views2D(probs, boxes, uv, conf, {"segment_s": t1 - t0, "keypoints_s": t2 - t1})


# ---------------------------------------------------------------------------------------------
# stages 2-4

def estimate(est: Estimator, views: list[ViewData], p2d: Views2D, subset=None, side: str = "right",
             object_mode: str = DEFAULT_OBJECT_MODE, wTh_gt=None, hull_res: int = 96,
             fit_steps=None) -> dict:
    """Hand and object from the 2D predictions of the views ``subset`` (indices; None = all).

    Returns {"fit": HandFit, "triangulation", "wTh", "hand" (v_h, f), "object" (MeshResult, hand frame),
    "object_tsdf", "hull", "stages" {name: MeshResult} (the ablation meshes), "timings"}.
    """
    from hoi_core.hand.frames import inverse

    if object_mode not in OBJECT_MODES:
        raise InputError(f"--object {object_mode!r}: choose one of {', '.join(OBJECT_MODES)}")
    sel = list(range(len(views))) if subset is None else list(subset)
    vs = [views[i] for i in sel]
    fit, tri, timings = fit_hand_views(est, views, p2d, sel, side, fit_steps)
    wTh = np.asarray(wTh_gt, dtype=np.float64) if wTh_gt is not None else fit.wTh
    hTw = inverse(wTh)
    hand_h = (fit.vertices_w @ hTw[:3, :3].T + hTw[:3, 3], np.asarray(fit.faces, np.int64))
    obj = object_from_views(est, vs, [p2d.probs[i] for i in sel], fit, wTh, object_mode, hull_res)
    timings.update(obj.pop("timings"))
    return {"fit": fit, "triangulation": tri, "wTh": wTh, "hand": hand_h, "timings": timings, **obj}


def fit_hand_views(est: Estimator, views: list[ViewData], p2d: Views2D, sel: list[int], side: str = "right",
                   fit_steps=None):
    """The hand model fitted to the 2D predictions of views ``sel``: triangulated joints (2+ views),
    every view's keypoints and hand silhouette. Returns (HandFit, Triangulation | None, timings)."""
    from hoi_core.estimate.handfit import fit_hand
    from hoi_core.estimate.triangulate import triangulate

    if not sel:
        raise InputError("0 views selected")
    vs = [views[i] for i in sel]
    uv, conf = p2d.uv[sel], p2d.conf[sel]
    if not np.any(conf > 0.05):
        seen = ", ".join(f"{v.name}: {'no hand blob' if p2d.boxes[i] is None else 'low confidence'}"
                         for i, v in zip(sel, vs))
        raise HandNotFound(f"no hand found in the {len(vs)} view(s) ({seen}); the segmenter sees no hand "
                           "(is the hand in the image, and lit?)")
    timings = {}
    t0 = time.perf_counter()
    Ks = np.stack([v.K for v in vs])
    cTws = np.stack([v.cTw for v in vs])
    tri = triangulate(np.nan_to_num(uv), conf, Ks, cTws, noise_scale=TRI_NOISE_SCALE) if len(vs) >= 2 else None
    t1 = time.perf_counter()
    timings["triangulate_s"] = t1 - t0
    fviews = []
    for i, v in zip(sel, vs):
        p = p2d.probs[i]
        fviews.append({"K": v.K, "cTw": v.cTw, "uv": np.nan_to_num(p2d.uv[i]), "conf": p2d.conf[i],
                       "sil": p[..., 1] > 0.5, "occl": (p[..., 2] + p[..., 3]) > 0.5})
    model = est.hand_model(side)
    w = float(p2d.silhouette_weight)
    if tri is not None:
        fit = fit_hand(model, fviews, joints_w=tri.points, joints_w_valid=tri.valid, prior=est.prior,
                       steps=fit_steps, w_sil=w, w_cover=w)
    else:
        fit = fit_hand(model, fviews, prior=est.prior, steps=fit_steps, w_sil=w, w_cover=w)
    timings["fit_s"] = time.perf_counter() - t1
    return fit, tri, timings


def object_from_views(est: Estimator, vs, probs, fit, wTh, object_mode: str, hull_res: int = 96) -> dict:
    """Occlusion-aware hull (+ resolver, + SVHO prior) of the held object in the hand frame ``wTh``.

    ``stages`` holds the mesh of every stage computed (the ablation): ``hull`` (the 96³ hull alone),
    ``resolver`` (the resolver's TSDF on the 64³ grid, carved by the hull's free space) and
    ``resolver+svho`` (where no view sees the space free, the resolver blended half-half with the
    SVHO code prior carved the same way).
    """
    from hoi_core.estimate.hull import occlusion_hull
    from hoi_core.estimate.raycast import Raycaster
    from hoi_core.geometry.grid import hand_grid
    from hoi_core.geometry.marching import grid_to_mesh
    from hoi_core.hand.frames import inverse

    timings, skipped = {}, {}
    t0 = time.perf_counter()
    faces = np.asarray(fit.faces, np.int64)
    rc = Raycaster([(fit.vertices_w, faces, 1)])
    hand_depth = [rc.render(v.K, v.cTw, v.width, v.height)[1] for v in vs]
    t1 = time.perf_counter()
    timings["hand_depth_s"] = t1 - t0
    hviews = [{"K": v.K, "cTw": v.cTw, "width": v.width, "height": v.height, "probs": p} for v, p in zip(vs, probs)]
    hull = occlusion_hull(hviews, wTh, hand_grid(hull_res), hand_depth=hand_depth)
    t2 = time.perf_counter()
    timings["hull_s"] = t2 - t1
    stages = {"hull": hull.mesh()}
    tsdf, grid, mesh = hull.tsdf(), hull.grid, stages["hull"]
    if object_mode != "hull":
        from hoi_core.geometry.sdf import mesh_to_tsdf
        from hoi_core.models.resolver import carve, resolve
        if est.resolver is None:
            raise InputError(f"--object {object_mode} needs the resolver model")
        rcfg = est.resolver.cfg
        g = hand_grid(rcfg.res)
        hull_r = occlusion_hull(hviews, wTh, g, hand_depth=hand_depth) if g != hull.grid else hull
        hTw = inverse(wTh)
        hand_tsdf = mesh_to_tsdf(fit.vertices_w @ hTw[:3, :3].T + hTw[:3, 3], faces, g, rcfg.trunc)
        t3 = time.perf_counter()
        timings["resolver_inputs_s"] = t3 - t2
        tsdf = carve(resolve(est.resolver, hull_r, hand_tsdf), hull_r)
        grid = g
        mesh = stages["resolver"] = grid_to_mesh(tsdf, grid)
        timings["resolver_s"] = time.perf_counter() - t3
        if object_mode == "resolver+svho":
            t4 = time.perf_counter()
            try:
                tsdf = svho_prior_fused(est, vs, wTh, tsdf, hull_r)
            except InputError as e:   # SVHO cannot crop around this hand frame (behind a camera)
                skipped["resolver+svho"] = str(e)
            else:
                mesh = stages["resolver+svho"] = grid_to_mesh(tsdf, grid)
            timings["svho_prior_s"] = time.perf_counter() - t4
    return {"object": mesh, "object_tsdf": tsdf, "object_grid": grid, "hull": hull, "stages": stages,
            "skipped": skipped, "timings": timings}


def svho_prior_fused(est: Estimator, vs, wTh, resolved_tsdf: np.ndarray, hull) -> np.ndarray:
    """The SVHO code prior's object TSDF (from these views, in the estimated hand frame), carved by
    the hull's free space, averaged with the resolver's TSDF where no view sees the space free."""
    from hoi_core.infer.reconstruct import decode_part, fuse_indices, predict_views
    from hoi_core.models.resolver import carve
    if est.svho is None:
        raise InputError("--object resolver+svho needs the SVHO model")
    pred = predict_views(est.svho, vs, wTh)
    idx = fuse_indices(est.svho, pred, None, "mean")
    sv, _, _ = decode_part(est.svho, "object", idx["object"], hull.grid.res)
    if sv.shape != resolved_tsdf.shape:
        raise InputError(f"SVHO grid {sv.shape} differs from the resolver's {resolved_tsdf.shape}")
    carved = carve(sv, hull)
    unseen = hull.n_free < 1
    return np.where(unseen, 0.5 * (resolved_tsdf + carved), resolved_tsdf).astype(np.float32)


# ---------------------------------------------------------------------------------------------
# the Result

def begin(frame, views, wrist: str):
    """The start of a ``hoi reconstruct`` from images: (start time, frame Path, the views' ViewData);
    clear errors for a bad ``--wrist``, no views, unreadable images or inconsistent cameras."""
    t_all = time.perf_counter()
    if wrist not in ("estimate", "gt"):
        raise InputError(f"--wrist {wrist!r}: choose estimate or gt")
    frame = Path(frame)
    return t_all, frame, load_image_views(frame, views)


def reconstruct_image_only(frame, views: str | None = None, est: Estimator | None = None,
                           object_mode: str = DEFAULT_OBJECT_MODE, wrist: str = "estimate", side: str | None = None,
                           segmenter=None, keypoints=None, resolver=None, svho=None, prior: dict | None = None):
    """``hoi reconstruct FRAME_DIR`` on images and cameras alone → (Result, details).

    ``prior`` (``hoi reconstruct --prior``): {"checkpoint": G-HOP checkpoint or None (shipped), "category":
    a category name or None (unconditional), "steps": refinement steps} — the object (and θ) refined by the
    G-HOP prior on its 64³ grid from this route's hull (:func:`refine_with_prior`, docs/ghop.md)."""
    from hoi_core import __version__
    from hoi_core.result import Mesh, Result, View

    t_all, frame, vdata = begin(frame, views, wrist)
    if side is None:
        side = _side_of(frame)      # an input: checked before the models load
    t0 = time.perf_counter()
    if est is None:
        est = Estimator.load(segmenter, keypoints, resolver, svho,
                             need_resolver=object_mode != "hull", need_svho=object_mode == "resolver+svho")
    t_load = time.perf_counter() - t0
    wTh_gt = None
    if wrist == "gt":
        from hoi_core.data.frames import frame_wTh
        wTh_gt = frame_wTh(frame)
    if prior is not None and side != "right":
        raise InputError("--prior: the G-HOP prior's hand channels are the right hand's (a left hand is not supported)")
    p2d = predict_2d(est, vdata)
    r = estimate(est, vdata, p2d, None, side, object_mode, wTh_gt)
    fit = r["fit"]
    if prior is not None:
        r = refine_with_prior(est, vdata, p2d, r, **prior)
        object_mode = f"{object_mode}+ghop"
    timings = {"load_models_s": t_load, **p2d.timings, **r["timings"]}
    timings["total_s"] = time.perf_counter() - t_all
    timings = {k: round(float(v), 4) for k, v in timings.items()}
    obj = r["object"]
    source = {"kind": "reconstruction", "method": f"image-only/{object_mode}", "wrist": wrist,
              "views_used": ",".join(v.name for v in vdata), "frame": str(frame.resolve()),
              "hand_init": fit.init, "reproj_px_median": round(float(fit.reproj_px_median), 3),
              "triangulated_joints": int(r["triangulation"].valid.sum()) if r["triangulation"] is not None else 0,
              **{f"model_{k}": v for k, v in est.paths.items()}}
    if not obj.ok:
        source["object_missing"] = obj.reason
    for stage, why in r.get("skipped", {}).items():
        source[f"skipped_{stage}"] = why
    result = Result(
        wTh=r["wTh"], hand=Mesh(r["hand"][0].astype(np.float32), r["hand"][1].astype(np.int32)),
        object=Mesh(obj.vertices, obj.faces) if obj.ok else None, id=f"{frame.name}-image-only-{len(vdata)}v",
        side=side, views=[View(v.name, v.width, v.height, v.K, v.cTw, v.image_path) for v in vdata],
        source=source, timings=timings, versions=_versions(__version__),
        hand_params={"model": "builtin", "global_orient": fit.global_orient.tolist(),
                     "hand_pose": np.asarray(r.get("hand_pose", fit.hand_pose)).tolist(),
                     "betas": fit.betas.tolist(), "transl": fit.transl.tolist()},
        joints_w=r.get("joints_w", fit.joints_w))
    if "prior" in r:
        result.source["prior"] = r["prior"]
    return result, {"estimate": r, "views2d": p2d, "views": vdata}


def refine_with_prior(est: Estimator, vdata, p2d: Views2D, r: dict, checkpoint=None, category: str | None = None,
                      steps: int = 40, seed: int = 0) -> dict:
    """The estimate ``r`` (of every view in ``vdata``) with its object and articulation refined by the
    G-HOP prior (:func:`hoi_core.prior.guided.refine`): the occlusion-aware hull on the prior's 64³ grid
    is the start and its free space a hard constraint; the hand frame and shape stay the fit's. Returns
    ``r`` with "object", "hand", "hand_pose", "joints_w", "prior" and the timing ``prior_s`` replaced/added."""
    import torch

    from hoi_core.geometry.marching import grid_to_mesh
    from hoi_core.prior.guided import GuidedSettings, refine
    from hoi_core.prior.sample import load_prior

    t0 = time.perf_counter()
    model, _ = load_prior(checkpoint)
    model.eval()
    fit, wTh = r["fit"], r["wTh"]
    h64 = object_from_views(est, vdata, p2d.probs, fit, wTh, "hull", hull_res=model.cfg.res)
    hull = h64["hull"]
    out = refine(model, hull.tsdf(model.cfg.trunc), hull, fit.hand_pose, fit.betas, category=category,
                 settings=GuidedSettings(steps=steps), seed=seed)
    hand = model.hand_model()
    with torch.no_grad():
        ho = hand(hand_pose=torch.as_tensor(out["hand_pose"][None], dtype=hand.template.dtype),
                  betas=torch.as_tensor(np.asarray(fit.betas)[None], dtype=hand.template.dtype))
    v_h = ho.vertices[0].double().numpy()
    j_h = ho.joints[0].double().numpy()
    r = dict(r)
    r["object"] = grid_to_mesh(out["tsdf"], hull.grid)
    r["hand"] = (v_h, np.asarray(fit.faces, np.int64))
    r["hand_pose"] = out["hand_pose"]
    r["joints_w"] = j_h @ wTh[:3, :3].T + wTh[:3, 3]
    r["prior"] = {"checkpoint": str(checkpoint) if checkpoint else "shipped", "category": category,
                  "steps": int(steps), "losses_init": out["losses_init"], "losses": out["losses"]}
    r["timings"] = {**r["timings"], "prior_s": time.perf_counter() - t0}
    return r


def _side_of(frame: Path) -> str:
    """The hand side (:func:`hoi_core.data.frames.frame_side`: ``scene.json`` when present, else right;
    a corrupt ``scene.json`` is an InputError naming it)."""
    from hoi_core.data.frames import frame_side
    return frame_side(frame)


def _versions(v):
    import platform

    import torch
    return {"hoi": v, "torch": torch.__version__, "numpy": np.__version__, "python": platform.python_version()}


def frame_view_names(frame) -> list[str]:
    return view_names(Path(frame))
