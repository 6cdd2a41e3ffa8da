"""Multi-view SVHO inference: views → per-view index probabilities → fusion → decode → meshes → Result.

Steps (SVHO §3.2 and beyond):

1. each view is cropped around the projected hand-frame grid (``cTh = cTw @ wTh``) and all views go
   through the classifier as one batch;
2. the per-view softmax probabilities are fused (:func:`hoi_core.models.svho.fuse`: ``mean`` = Eq. 3,
   ``confidence``, ``mask``), the argmax index cube is looked up in the codebook;
3. the decoder evaluates the TSDF on the output grid near the surface only (coarse to fine, see
   :meth:`hoi_core.models.pvqvae.PVQVAE.decode_grid`; ``decode="dense"`` for the naive full grid);
4. marching cubes (:func:`hoi_core.geometry.marching.grid_to_mesh`) in the hand frame; the world
   meshes are ``wTh`` applied by the Result.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from hoi_core.errors import InputError
from hoi_core.data.frames import ViewData, frame_side, frame_wTh, load_view, view_names

PARTS = ("hand", "object")


def parse_views(spec: str | None, frame: Path) -> list[str]:
    """``"0,2,5"`` → ["00", "02", "05"] (names are also accepted); None → every view of the frame."""
    from hoi_core.data.format import view_name
    have = view_names(frame)
    if not have:
        raise InputError(f"{frame}/views: the frame has no views")
    if spec is None or spec.strip() in ("", "all"):
        return have
    out = []
    for tok in spec.split(","):
        tok = tok.strip()
        if not tok:
            continue
        name = view_name(int(tok)) if tok.isdigit() else tok
        if name not in have:
            raise InputError(f"--views: unknown view {tok!r} (this frame has views {', '.join(have)})")
        if name in out:
            raise InputError(f"--views: view {tok!r} given twice")
        out.append(name)
    if not out:
        raise InputError("--views: no view given")
    return out


@dataclass
class ViewPredictions:
    """Per-view outputs of the classifier for one frame (all on CPU)."""
    names: list
    probs: dict                   # part -> (C, K, n, n, n) softmax probabilities
    mask_cells: object = None     # torch tensor (C, 3, n, n, n)
    views: list = field(default_factory=list)   # ViewData
    wTh: np.ndarray | None = None
    timings: dict = field(default_factory=dict)


def load_frame_views(frame, names: list[str]) -> tuple[list[ViewData], np.ndarray]:
    frame = Path(frame)
    if not frame.is_dir():
        raise InputError(f"FRAME_DIR {frame}: not a folder")
    wTh = frame_wTh(frame)
    return [load_view(frame, n) for n in names], wTh


def predict_views(model, views: list[ViewData], wTh: np.ndarray, batch: int = 8) -> ViewPredictions:
    import torch

    from hoi_core.models.svho import crop_to_grid

    cfg = model.cfg
    t0 = time.perf_counter()
    imgs, Ks, cThs = [], [], []
    for v in views:
        cTh = v.cTw @ wTh
        img, Kc, _ = crop_to_grid(v.image, v.K, cTh, cfg.image_size, cfg.grid_center, cfg.grid_side,
                                  where=f"view {v.name} ({v.image_path})")
        imgs.append(img)
        Ks.append(Kc)
        cThs.append(cTh)
    t1 = time.perf_counter()
    dev = next(model.parameters()).device
    probs = {p: [] for p in PARTS}
    masks = []
    with torch.inference_mode():
        for i in range(0, len(views), batch):
            out = model(torch.from_numpy(np.stack(imgs[i:i + batch])).float().to(dev),
                        torch.from_numpy(np.stack(Ks[i:i + batch])).float().to(dev),
                        torch.from_numpy(np.stack(cThs[i:i + batch])).float().to(dev))
            for p in PARTS:
                probs[p].append(out[p].softmax(1).cpu())
            masks.append(out["mask_cells"].cpu())
    t2 = time.perf_counter()
    return ViewPredictions([v.name for v in views], {p: torch.cat(v) for p, v in probs.items()},
                           torch.cat(masks), views, wTh, {"crop_s": t1 - t0, "classify_s": t2 - t1})


def fuse_indices(model, pred: ViewPredictions, subset: list[int] | None, fusion: str) -> dict:
    """Fused argmax index cubes {part: (n, n, n) long} for the views ``subset`` (indices into pred)."""
    from hoi_core.models.svho import PART_MASK_LABEL, fuse
    sel = list(range(len(pred.names))) if subset is None else list(subset)
    out = {}
    for p in PARTS:
        probs = pred.probs[p][sel]
        mc = pred.mask_cells[sel][:, PART_MASK_LABEL[p]] if pred.mask_cells is not None else None
        out[p] = fuse(probs, fusion, mc).argmax(0)
    return out


def decode_part(model, part: str, indices, res: int, decode: str = "near"):
    """Index cube → (tsdf (res³) numpy metres, MeshResult in the hand frame, timings)."""
    import torch

    from hoi_core.geometry.grid import GridSpec
    from hoi_core.geometry.marching import grid_to_mesh

    ae = model.ae_hand if part == "hand" else model.ae_object
    t0 = time.perf_counter()
    with torch.inference_mode():
        codes = ae.codes_from_indices(indices[None].to(ae.quantizer.codebook.device))[0]
        tsdf = ae.decode_grid(codes, res, mode=decode).cpu().numpy()
    t1 = time.perf_counter()
    grid = GridSpec(res, tuple(ae.cfg.grid_center), ae.cfg.grid_side, "h")
    mesh = grid_to_mesh(tsdf, grid, level=0.0)
    t2 = time.perf_counter()
    return tsdf, mesh, {f"decode_{part}_s": t1 - t0, f"marching_{part}_s": t2 - t1}


def reconstruct_from_predictions(model, pred: ViewPredictions, subset=None, fusion: str = "mean",
                                 res: int | None = None, decode: str = "near") -> dict:
    t0 = time.perf_counter()
    idx = fuse_indices(model, pred, subset, fusion)
    timings = {"fuse_s": time.perf_counter() - t0}
    res = int(res or model.ae_hand.cfg.res)
    parts = {}
    for p in PARTS:
        tsdf, mesh, t = decode_part(model, p, idx[p], res, decode)
        timings.update(t)
        parts[p] = {"indices": idx[p], "tsdf": tsdf, "mesh": mesh}
    return {"parts": parts, "timings": timings}


def versions() -> dict:
    import platform

    import torch

    from hoi_core import __version__
    return {"hoi": __version__, "torch": torch.__version__, "numpy": np.__version__,
            "python": platform.python_version()}


def reconstruct_frame(frame, checkpoint, views: str | None = None, fusion: str = "mean",
                      res: int | None = None, decode: str = "near", per_view: bool = False,
                      model=None, meta=None):
    """Reconstruct one dataset frame; returns a :class:`hoi_core.result.Result` (not written)."""
    import torch

    from hoi_core.models.svho import FUSIONS, SVHO
    from hoi_core.result import Mesh, PerView, Result, View

    t_all = time.perf_counter()
    if fusion not in FUSIONS:
        raise InputError(f"--fusion {fusion!r}: choose one of {', '.join(FUSIONS)}")
    if decode not in ("near", "dense"):
        raise InputError(f"--decode {decode!r}: choose near or dense")
    if res is not None and (res < 16 or res % 8):
        raise InputError(f"--res {res}: use a multiple of 8, at least 16 (e.g. 64 or 128)")
    frame = Path(frame)
    if not frame.is_dir():
        raise InputError(f"FRAME_DIR {frame}: not a folder")
    names = parse_views(views, frame)
    # the side rule of hoi_core.data.frames: no scene.json, or no hand.side in it → right;
    # a corrupt file → InputError naming it (it used to give "right" silently: field report D12)
    side = frame_side(frame)
    t0 = time.perf_counter()
    if model is None:
        model, meta = SVHO.load(checkpoint)
    t_load = time.perf_counter() - t0
    t0 = time.perf_counter()
    vdata, wTh = load_frame_views(frame, names)
    t_read = time.perf_counter() - t0
    with torch.no_grad():  # scoped: a global set_grad_enabled(False) leaked into later training
        pred = predict_views(model, vdata, wTh)
        rec = reconstruct_from_predictions(model, pred, None, fusion, res, decode)
    meshes = {}
    reasons = {}
    for p in PARTS:
        m = rec["parts"][p]["mesh"]
        if m.ok:
            meshes[p] = Mesh(m.vertices, m.faces)
        else:
            meshes[p] = None
            reasons[p] = m.reason
    if meshes["hand"] is None and meshes["object"] is None:
        from hoi_core.errors import HoiError
        raise HoiError(f"{frame}: the reconstruction has no surface for the hand ({reasons['hand']}) "
                       f"nor the object ({reasons['object']}); the model predicts empty space from these views")
    pv = []
    if per_view:
        for i, name in enumerate(names):
            r1 = reconstruct_from_predictions(model, pred, [i], "mean", res, decode)
            ms = {p: r1["parts"][p]["mesh"] for p in PARTS}
            pv.append(PerView(name, *(Mesh(ms[p].vertices, ms[p].faces) if ms[p].ok else None for p in PARTS)))
    timings = {"load_checkpoint_s": t_load, "read_views_s": t_read, **pred.timings, **rec["timings"]}
    timings["total_s"] = time.perf_counter() - t_all
    timings = {k: round(float(v), 4) for k, v in timings.items()}
    source = {"kind": "reconstruction", "method": "svho", "checkpoint": str(Path(checkpoint).resolve()) if checkpoint else "",
              "fusion": fusion, "decode": decode, "res": int(res or model.ae_hand.cfg.res),
              "views_used": ",".join(names), "frame": str(frame.resolve())}
    for p, r in reasons.items():
        source[f"{p}_missing"] = r
    result = Result(
        wTh=wTh, hand=meshes["hand"], object=meshes["object"], id=f"{frame.name}-svho-{len(names)}v",
        side=side,
        views=[View(v.name, v.width, v.height, v.K, v.cTw, v.image_path) for v in vdata],
        per_view=pv, source=source, timings=timings, versions=versions())
    return result, rec
