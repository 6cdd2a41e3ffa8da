"""iHOI inference: ``hoi reconstruct FRAME --method ihoi [--views 0]`` (docs/ihoi.md).

On an image-only frame folder (``views/<vv>/rgb.png`` + ``camera.json``; nothing else is read):

1. **Hand.** The image-only route's 2D networks (segmenter, keypoint heatmaps) and the fit of the hand
   model (:func:`hoi_core.infer.image_only.fit_hand_views`): with one view, a single-view fit to the
   keypoints and the hand silhouette, whose depth comes from the model's size (its scale prior); with
   several, triangulation + fit. ``--wrist gt`` uses the annotated hand instead (the protocol of the
   thesis's "GT θ" rows). The fitted ``wTh`` defines the hand frame.
2. **Object SDF.** Each view is cropped around the projected hand-frame grid; the iHOI network
   (:mod:`hoi_core.models.ihoi`) gives the SDF at every grid point, its per-view features fused by the
   visibility-weighted mean and max.
3. **Carving** (2+ views, ``carve=True`` / ``--carve``; off by default because with the shipped
   segmenter's masks it lowered F@10 with the annotated hand on every held-out set, docs/ihoi.md): the occlusion-aware hull of the image-only route
   (:func:`hoi_core.estimate.hull.occlusion_hull`) from the segmenter's probabilities; space it sees as
   free is made free (:func:`hoi_core.models.resolver.carve`).
4. **Hand refinement** (on by default; iHOI's test-time optimisation): the 45-D pose is optimised
   against the *frozen* predicted SDF — penetration (hand vertices inside the object) and contact (each
   contact zone of the grasp module whose nearest point is within ``contact_mm`` of the surface is
   pulled onto it) — with a pull back to the fitted pose; the wrist frame stays fixed.
5. Marching cubes → the standard Result (hand and object meshes, the hand's parameters and joints).
"""
from __future__ import annotations

import functools
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hoi_core.errors import InputError

DEFAULT_RES = 64


@dataclass
class HandInput:
    """The hand iHOI is conditioned on: its frame, articulation and shape."""
    wTh: np.ndarray
    hand_pose: np.ndarray
    betas: np.ndarray
    side: str = "right"
    source: str = "estimate"
    fit: object = None
    global_orient: np.ndarray | None = None
    transl: np.ndarray | None = None


@dataclass
class SDFPrediction:
    tsdf: np.ndarray
    grid: object
    views_used: list = field(default_factory=list)
    views_skipped: dict = field(default_factory=dict)


@functools.lru_cache(maxsize=None)
def _hand(side: str):
    """The built-in hand of ``side`` and its contact zones, built once per process (an evaluation
    decodes, refines and meshes hundreds of hands)."""
    from hoi_core.grasp.synthesize import hand_zones
    from hoi_core.hand.model import HandModel
    hm = HandModel.builtin(side)
    return hm, [np.asarray(z, np.int64) for z in hand_zones(hm).zones.values() if len(z)]


def crops_for(model, views, wTh: np.ndarray):
    """(crops (V, 3, S, S), K_crop (V, 3, 3), cTh (V, 4, 4), names, skipped {name: why}) of the views
    whose camera sees the hand-frame grid in front of it."""
    from hoi_core.models.svho import crop_to_grid
    cfg = model.cfg
    imgs, Ks, cThs, names, skipped = [], [], [], [], {}
    for v in views:
        cTh = v.cTw @ wTh
        try:
            img, Kc, _ = crop_to_grid(v.image, v.K, cTh, cfg.image_size, cfg.grid_center, cfg.grid_side,
                                      where=f"view {v.name}")
        except InputError as e:
            skipped[v.name] = str(e)
            continue
        imgs.append(img)
        Ks.append(Kc)
        cThs.append(cTh)
        names.append(v.name)
    if not imgs:
        raise InputError("iHOI: the estimated hand-frame grid is behind every camera (" +
                         "; ".join(f"{k}: {w}" for k, w in skipped.items()) + ")")
    return np.stack(imgs), np.stack(Ks), np.stack(cThs), names, skipped


def predict_sdf(model, views, hand: HandInput, res: int = DEFAULT_RES, chunk: int = 32768,
                decode: str = "near", stats: dict | None = None) -> SDFPrediction:
    """The fused iHOI SDF (metres, ±trunc) on the hand grid at ``res`` from ``views`` (ViewData).

    ``decode="near"`` (default) evaluates the network coarse to fine, only near the surface
    (:func:`hoi_core.geometry.grid_torch.decode_near`; identical in the band, ``bench/ihoi.py``);
    ``"dense"`` at every voxel."""
    import torch

    from hoi_core.geometry.grid import hand_grid
    from hoi_core.geometry.grid_torch import decode_near, voxel_centres_n
    from hoi_core.hand.embedding import hand_frame_output

    if decode not in ("near", "dense"):
        raise InputError(f"decode {decode!r}: choose near or dense")
    grid = hand_grid(res)
    crops, Ks, cThs, names, skipped = crops_for(model, views, hand.wTh)
    V = len(names)
    hp = torch.from_numpy(np.asarray(hand.hand_pose, np.float32))[None]
    out_h = None
    if model.cfg.embed == "joints":
        out_h = hand_frame_output(_hand(hand.side)[0], hp,
                                  torch.from_numpy(np.asarray(hand.betas, np.float32))[None])
    centre = torch.tensor(grid.center, dtype=torch.float32)
    half = grid.side / 2
    trunc = model.cfg.trunc
    with torch.inference_mode():
        enc = model.encode(torch.from_numpy(crops).float())
        K_t, c_t = torch.from_numpy(Ks).float(), torch.from_numpy(cThs).float()

        def ev(pts_n):
            out = []
            for s in range(0, len(pts_n), chunk):
                p = (pts_n[s:s + chunk] * half + centre)[None]
                f, w = model.view_features(enc, K_t, c_t, p.expand(V, -1, -1))
                out.append(model.decode(model.fuse(f[None], w[None]), p, model.condition(p, out_h, hp))[0] / trunc)
            return torch.cat(out) if out else pts_n.new_zeros(0)

        if decode == "dense":
            vals = ev(voxel_centres_n(res)).reshape(res, res, res)
            if stats is not None:
                stats["points"] = res ** 3
        else:
            vals = decode_near(ev, res, grid.side / trunc, stats=stats)
    tsdf = (vals.clamp(-1, 1) * trunc).numpy().astype(np.float32)
    return SDFPrediction(tsdf, grid, names, skipped)


def refine_hand(tsdf: np.ndarray, grid, hand: HandInput, steps: int = 60, lr: float = 0.02,
                contact_mm: float = 10.0, w_pen: float = 1.0, w_contact: float = 0.3, w_prior: float = 0.02):
    """iHOI's test-time hand refinement against a frozen object SDF (hand frame; the wrist frame is
    fixed, only the 45-D pose moves). Returns (hand_pose (45,), stats dict)."""
    import torch

    from hoi_core.geometry.grid_torch import sample_values
    from hoi_core.hand import limits as hand_limits
    from hoi_core.hand.embedding import hand_frame_output

    hm, zones = _hand(hand.side)
    vals = torch.from_numpy(np.asarray(tsdf, np.float32))
    be = torch.from_numpy(np.asarray(hand.betas, np.float32))[None]
    hp0 = torch.from_numpy(np.asarray(hand.hand_pose, np.float32))[None]
    hp = hp0.clone().requires_grad_(True)
    opt = torch.optim.Adam([hp], lr=lr)
    thr = contact_mm / 1000.0

    def terms(x):
        v = hand_frame_output(hm, x, be).vertices[0]
        s = sample_values(vals, grid, v)
        pen = torch.relu(-s)
        zmin = torch.stack([s[z].min() for z in zones])
        near = (zmin.detach() < thr) & (zmin.detach() > 0)
        contact = (torch.relu(zmin) * near).sum()
        return pen, contact

    with torch.no_grad():
        pen0, con0 = terms(hp0)
    for _ in range(int(steps)):
        pen, contact = terms(hp)
        loss = w_pen * (pen ** 2).sum() * 1e4 + w_contact * contact * 10 + w_prior * ((hp - hp0) ** 2).sum()
        opt.zero_grad()
        loss.backward()
        opt.step()
        with torch.no_grad():
            hp.copy_(hand_limits.clamp(hp, side=hand.side))
    with torch.no_grad():
        pen1, con1 = terms(hp)
    stats = {"penetration_max_mm_before": round(float(pen0.max()) * 1000, 3),
             "penetration_max_mm_after": round(float(pen1.max()) * 1000, 3),
             "penetrating_vertices_before": int((pen0 > 0).sum()), "penetrating_vertices_after": int((pen1 > 0).sum()),
             "contact_gap_mm_before": round(float(con0) * 1000, 3), "contact_gap_mm_after": round(float(con1) * 1000, 3),
             "steps": int(steps)}
    return hp.detach().numpy()[0].astype(np.float64), stats


def hand_from_fit(fit, side: str) -> HandInput:
    return HandInput(fit.wTh, np.asarray(fit.hand_pose, np.float64), np.asarray(fit.betas, np.float64), side,
                     "estimate", fit, np.asarray(fit.global_orient, np.float64), np.asarray(fit.transl, np.float64))


def hand_from_annotations(frame, side: str | None = None) -> HandInput:
    """The frame's annotated hand (the "GT θ" protocol)."""
    from hoi_core.data.frames import frame_hand, frame_wTh
    h = frame_hand(frame)
    return HandInput(frame_wTh(frame), h["hand_pose"], h["betas"], side or h["side"], "gt", None,
                     h["global_orient"], h["transl"])


def hand_world(hand: HandInput, hand_pose: np.ndarray):
    """(vertices_w (V, 3), faces, joints_w (21, 3)) of the hand with ``hand_pose`` in its frame wTh."""
    import torch

    from hoi_core.hand.embedding import hand_frame_output
    hm = _hand(hand.side)[0]
    with torch.no_grad():
        out = hand_frame_output(hm, torch.from_numpy(np.asarray(hand_pose, np.float32))[None],
                                torch.from_numpy(np.asarray(hand.betas, np.float32))[None])
    T = np.asarray(hand.wTh, np.float64)
    ap = lambda x: x.double().numpy()[0] @ T[:3, :3].T + T[:3, 3]  # noqa: E731
    return ap(out.vertices), np.asarray(hm.faces, np.int64), ap(out.joints)


def reconstruct_ihoi(frame, views: str | None = None, checkpoint=None, wrist: str = "estimate",
                     side: str | None = None, carve: bool = False, refine: bool = True, res: int = DEFAULT_RES,
                     segmenter=None, keypoints=None, est=None, model=None):
    """``hoi reconstruct FRAME --method ihoi`` → (Result, details)."""
    import torch

    from hoi_core import __version__
    from hoi_core.geometry.marching import grid_to_mesh
    from hoi_core.infer.image_only import Estimator, _side_of, _versions, begin, fit_hand_views, predict_2d
    from hoi_core.models.ihoi import IHOI
    from hoi_core.models.weights import path as shipped
    from hoi_core.result import Mesh, Result, View

    t_all, frame, vdata = begin(frame, views, wrist)
    t0 = time.perf_counter()
    if model is None:
        ckpt = Path(checkpoint) if checkpoint else shipped("ihoi")
        model, _ = IHOI.load(ckpt)
    else:
        ckpt = checkpoint or "(model given)"
    need_2d = wrist == "estimate" or (carve and len(vdata) >= 2)
    if est is None and need_2d:
        est = Estimator.load(segmenter, keypoints, need_resolver=False)
    timings = {"load_models_s": time.perf_counter() - t0}
    side = side or _side_of(frame)
    p2d = predict_2d(est, vdata) if need_2d else None
    if p2d is not None:
        timings.update(p2d.timings)
    if wrist == "estimate":
        fit, _, tfit = fit_hand_views(est, vdata, p2d, list(range(len(vdata))), side)
        timings.update(tfit)
        hand = hand_from_fit(fit, side)
    else:
        hand = hand_from_annotations(frame, side)
    t1 = time.perf_counter()
    torch_threads = torch.get_num_threads()
    pred = predict_sdf(model, vdata, hand, res)
    timings["sdf_s"] = time.perf_counter() - t1
    tsdf = pred.tsdf
    carved = False
    if carve and len(vdata) >= 2:
        t2 = time.perf_counter()
        tsdf = carve_by_hull(tsdf, pred.grid, vdata, p2d, hand)
        carved = True
        timings["carve_s"] = time.perf_counter() - t2
    refine_stats = None
    hp = hand.hand_pose
    skip_refine = refine and not (tsdf < 0).any()     # no object surface: nothing to refine against
    if refine and not skip_refine:
        t3 = time.perf_counter()
        hp, refine_stats = refine_hand(tsdf, pred.grid, hand)
        timings["refine_s"] = time.perf_counter() - t3
    mesh = grid_to_mesh(tsdf, pred.grid)
    vw, faces, joints_w = hand_world(hand, hp)
    T = np.asarray(hand.wTh, np.float64)
    hTw = np.linalg.inv(T)
    timings["total_s"] = time.perf_counter() - t_all
    source = {"kind": "reconstruction", "method": "ihoi", "wrist": wrist, "views_used": ",".join(pred.views_used),
              "frame": str(frame.resolve()), "model_ihoi": str(ckpt), "carved": carved,
              "refined": refine_stats is not None, "embed": model.cfg.embed, "torch_threads": torch_threads}
    if est is not None:
        source.update({f"model_{k}": v for k, v in est.paths.items()})
    for name, why in pred.views_skipped.items():
        source[f"skipped_view_{name}"] = why
    if refine_stats:
        source.update({f"refine_{k}": v for k, v in refine_stats.items()})
    if skip_refine:
        source["refine_skipped"] = "no object surface to refine the hand against"
    if not mesh.ok:
        source["object_missing"] = mesh.reason
    hand_params = {"model": "builtin", "hand_pose": np.asarray(hp).tolist(), "betas": np.asarray(hand.betas).tolist()}
    if hand.global_orient is not None:
        hand_params.update({"global_orient": np.asarray(hand.global_orient).tolist(),
                            "transl": np.asarray(hand.transl).tolist()})
    vh = vw @ hTw[:3, :3].T + hTw[:3, 3]
    result = Result(
        wTh=T, hand=Mesh(vh.astype(np.float32), faces.astype(np.int32)),
        object=Mesh(mesh.vertices, mesh.faces) if mesh.ok else None,
        id=f"{frame.name}-ihoi-{len(pred.views_used)}v", side=side,
        views=[View(v.name, v.width, v.height, v.K, v.cTw, v.image_path) for v in vdata if v.name in pred.views_used],
        source=source, timings={k: round(float(v), 4) for k, v in timings.items()},
        versions=_versions(__version__), hand_params=hand_params, joints_w=joints_w)
    return result, {"prediction": pred, "tsdf": tsdf, "hand": hand, "views2d": p2d, "views": vdata,
                    "refine": refine_stats}


def carve_by_hull(tsdf: np.ndarray, grid, views, p2d, hand: HandInput) -> np.ndarray:
    """Space that the views' occlusion-aware hull sees as free is made free (2+ views)."""
    from hoi_core.estimate.hull import occlusion_hull
    from hoi_core.estimate.raycast import Raycaster
    from hoi_core.models.resolver import carve

    vw, faces, _ = hand_world(hand, hand.hand_pose)
    rc = Raycaster([(vw, faces, 1)])
    depth = [rc.render(v.K, v.cTw, v.width, v.height)[1] for v in views]
    hv = [{"K": v.K, "cTw": v.cTw, "width": v.width, "height": v.height, "probs": p} for v, p in zip(views, p2d.probs)]
    hull = occlusion_hull(hv, hand.wTh, grid, hand_depth=depth)
    return carve(tsdf, hull)
