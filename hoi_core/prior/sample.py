"""Sampling the G-HOP prior: ``hoi prior sample --category mug --n 8 --out DIR``.

DDIM (η = 0, ``steps``) with classifier-free guidance ``guidance`` draws interaction grids of a category;
each is decoded to the object's TSDF (marching cubes on the 64³ hand grid → the object mesh) and the hand's
skeletal field, from which :func:`hoi_core.hand.skeletal.fit_pose_to_field` recovers the articulation and
shape of the built-in right hand (the field lives in the hand frame, so the wrist is the identity).

Output::

    DIR/000/ ... DIR/<n-1>/    Result folders (docs/result-format.md; source kind "synthesis", method "ghop")
    DIR/summary.json           per sample: field-fit residual, the hand's penetration into the sampled object,
                               contact regions; over samples: the diversity figure (thesis Fig. 7.12: the
                               standard deviation of each hand vertex over the samples, averaged over
                               vertices, cm), seconds per sample

A sample whose object surface is empty (the decoded TSDF has no zero crossing) keeps its hand and is
reported in the summary with ``object_empty``.
"""
from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np

from hoi_core.errors import InputError


def load_prior(path=None):
    """The G-HOP model of ``path`` (a ``kind "ghop"`` checkpoint), or the shipped one."""
    from hoi_core.models.ghop import GHOP

    if path is None:
        from hoi_core.models.weights import path as shipped
        path = shipped("ghop")
    return GHOP.load(path)


def category_index(category: str) -> int:
    from hoi_core.objects import CATEGORIES

    if category not in CATEGORIES:
        raise InputError(f"--category {category!r}: unknown (choose from {', '.join(CATEGORIES)})")
    return CATEGORIES.index(category)


def hand_vertex_std_cm(vertices: np.ndarray) -> float:
    """Diversity (thesis Fig. 7.12): per-vertex standard deviation over samples (S, V, 3), averaged over
    vertices, in cm (the norm of the per-axis standard deviations)."""
    v = np.asarray(vertices, dtype=np.float64)
    if len(v) < 2:
        return 0.0
    return float(np.linalg.norm(v.std(axis=0), axis=-1).mean() * 100.0)


def sample(model, category: str, n: int, seed: int = 0, steps: int = 50, guidance: float = 2.0,
           fit_steps: int = 300) -> list[dict]:
    """``n`` decoded samples: dicts with tsdf (R³, m), hand_pose (45,), betas (10,), field_loss, seconds."""
    import torch

    if n < 1:
        raise InputError(f"--n must be at least 1, got {n}")
    if steps < 1:
        raise InputError(f"--steps must be at least 1, got {steps}")
    if not (np.isfinite(guidance) and guidance >= 0):
        raise InputError(f"--guidance must be a finite number >= 0, got {guidance}")
    ci = category_index(category)
    g = torch.Generator().manual_seed(int(seed))
    t0 = time.perf_counter()
    x = model.sample(torch.full((n,), ci, dtype=torch.long), steps=steps, guidance=guidance, generator=g)
    t_diff = time.perf_counter() - t0
    dec = model.decode(x, fit_hand=True, steps=fit_steps)
    total = time.perf_counter() - t0
    out = []
    for k in range(n):
        out.append({"tsdf": dec["tsdf"][k].numpy(), "hand_pose": dec["hand_pose"][k].float().numpy(),
                     "betas": dec["betas"][k].float().numpy(), "field_loss": float(dec["field_loss"][k]),
                     "seconds": {"diffusion": t_diff / n, "total": total / n}})
    return out


def to_result(model, s: dict, category: str, k: int, meta: dict):
    """One sample as a :class:`hoi_core.result.Result` (hand frame = world) + its quality record."""
    import torch

    from hoi_core.geometry.marching import grid_to_mesh
    from hoi_core.grasp import quality as Q
    from hoi_core.grasp.synthesize import hand_zones
    from hoi_core.result import Mesh, Result

    hm = model.hand_model()
    with torch.no_grad():
        out = hm(hand_pose=torch.from_numpy(s["hand_pose"][None]).to(hm.template.dtype),
                 betas=torch.from_numpy(s["betas"][None]).to(hm.template.dtype))
    hv = out.vertices[0].double().numpy()
    hf = np.asarray(hm.faces, dtype=np.int64)
    mesh = grid_to_mesh(s["tsdf"], model.cfg.grid(), largest_component=True)
    rec = {"sample": f"{k:03d}", "field_loss": s["field_loss"], "object_empty": not mesh.ok,
           "seconds": s["seconds"]}
    obj = None
    if mesh.ok:
        obj = Mesh(mesh.vertices.astype(np.float32), mesh.faces.astype(np.int32))
        hf_closed = np.asarray(getattr(hm, "faces_closed", hm.faces))
        q = Q.static_quality(hv, hf_closed, hand_zones(hm).labels, mesh.vertices.astype(np.float64),
                             mesh.faces.astype(np.int64), volume=False)
        rec.update(max_penetration_mm=q["max_penetration_mm"], n_contact_regions=q["n_contact_regions"],
                   contact=q["min_distance_mm"] <= 0.0 or q["n_contact_regions"] > 0)
    params = {"model": "builtin", "global_orient": [0.0] * 3, "hand_pose": [float(x) for x in s["hand_pose"]],
              "betas": [float(x) for x in s["betas"]], "transl": [0.0] * 3}
    res = Result(wTh=np.eye(4), hand=Mesh(hv.astype(np.float32), hf.astype(np.int32)), object=obj,
                 id=f"ghop-{category}-{k:03d}", hand_params=params, object_category=category,
                 joints_w=out.joints[0].double().numpy(),
                 source={"kind": "synthesis", "method": "ghop", **meta}, timings=dict(s["seconds"]))
    return res, rec, hv


def sample_to_dir(out, category: str, n: int = 8, checkpoint=None, seed: int = 0, steps: int = 50,
                  guidance: float = 2.0, fit_steps: int = 300, overwrite: bool = False) -> dict:
    """Sample, write the Result folders and summary.json (all or nothing); returns the summary."""
    from hoi_core import atomic
    from hoi_core.result import write_result

    out = Path(out)
    if out.exists() and any(out.iterdir()) and not overwrite:
        raise InputError(f"--out {out}: exists and is not empty (pass --overwrite to replace it)")
    category_index(category)
    model, meta = load_prior(checkpoint)
    samples = sample(model, category, n, seed, steps, guidance, fit_steps)
    src = {"category": category, "seed": int(seed), "ddim_steps": int(steps), "guidance": float(guidance),
           "checkpoint_step": int(meta["info"].get("step", 0))}
    with atomic.atomic_dir(out, existing="replace", prefix=f".{out.name}.tmp-") as tmp_dir:
        tmp = Path(tmp_dir)
        recs, verts = [], []
        for k, s in enumerate(samples):
            res, rec, hv = to_result(model, s, category, k, src)
            write_result(res, tmp / f"{k:03d}")
            recs.append(rec)
            verts.append(hv)
        ok = [r for r in recs if not r["object_empty"]]
        summary = {"category": category, "n": n, **src,
                   "diversity_hand_vertex_std_cm": hand_vertex_std_cm(np.stack(verts)),
                   "object_empty": sum(r["object_empty"] for r in recs),
                   "contact_ratio": (sum(bool(r["contact"]) for r in ok) / len(ok)) if ok else 0.0,
                   "mean_max_penetration_mm": float(np.mean([r["max_penetration_mm"] for r in ok])) if ok else None,
                   "seconds_per_sample": float(np.mean([r["seconds"]["total"] for r in recs])),
                   "samples": recs}
        atomic.write_text(tmp / "summary.json", json.dumps(summary, indent=1) + "\n")
    return summary
