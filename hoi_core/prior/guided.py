"""Prior-guided reconstruction (thesis §7.4; issue 14 item 6; docs/ghop.md).

The image-only route (:mod:`hoi_core.infer.image_only`) gives a hand fit (θ, β, ``wTh``) and an object TSDF
on the 64³ hand grid from the occlusion-aware hull. Where the views leave the hull loose (2–4 views), the
G-HOP interaction prior can say what a held object next to *this* hand looks like. This module refines

* the object TSDF ``φ`` (64³, metres; a free offset per voxel on top of the route's TSDF) and
* the hand articulation θ (45; the hand frame ``wTh`` and β stay those of the fit),

by minimising

    L = w_prior · SDS(x₀(φ, θ))                       the prior's score on the interaction grid (x₀ form,
                                                      t annealed t_max → t_min, guidance, x̂₀ held fixed)
      + w_free · mean_{free voxels} relu(m − φ)² / trunc²   the hull's free space stays empty (mask constraint:
                                                      a voxel some view sees as background is never object)
      + w_data · mean (φ − φ₀)² / trunc²               stay near what the views support
      + w_pose · ‖θ − θ₀‖²                            stay near the keypoint fit
      + w_limits · joint-limit penalty

with Adam and a cosine-decayed learning rate, then carves the result by the hull's free space
(:func:`hoi_core.models.resolver.carve`), so the constraint holds exactly. The prior's weights are frozen.

Only right hands: the prior's hand channels are the built-in right hand's skeletal field (a left capture would
need the grid mirrored, not done).
"""
from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from hoi_core.errors import InputError
from hoi_core.prior.sds import frozen_weights, sds_parts


@dataclass(frozen=True)
class GuidedSettings:
    steps: int = 60
    lr_tsdf: float = 1e-3            # m per step (Adam) on the TSDF offset
    lr_pose: float = 5e-3            # rad
    guidance: float = 2.0
    t_max: float = 0.5               # fraction of the diffusion steps at the first step (less than grasp SDS:
    t_min: float = 0.1               # the start is already a reconstruction, not noise)
    w_prior: float = 1.0
    w_free: float = 10.0
    free_margin: float = 0.002       # m: free voxels are pushed to at least this distance outside
    w_data: float = 0.05
    w_pose: float = 1.0
    w_limits: float = 1.0
    refine_hand: bool = True

    def check(self) -> "GuidedSettings":
        if self.steps < 1:
            raise InputError(f"prior-guided refinement: steps must be >= 1, got {self.steps}")
        for k in ("lr_tsdf", "lr_pose", "guidance", "w_prior", "w_free", "w_data", "w_pose", "w_limits"):
            v = getattr(self, k)
            if not (math.isfinite(v) and v >= 0):
                raise InputError(f"prior-guided refinement: {k} must be a finite number >= 0, got {v}")
        if not 0.0 <= self.t_min <= self.t_max <= 1.0:
            raise InputError(f"prior-guided refinement: need 0 <= t_min <= t_max <= 1, got {self.t_min}, {self.t_max}")
        return self


def refine(model, tsdf0: np.ndarray, hull, hand_pose0: np.ndarray, betas: np.ndarray | None = None,
           category: str | int | None = None, settings: GuidedSettings | None = None, seed: int = 0) -> dict:
    """Refine an object TSDF (on the prior's 64³ hand grid, metres) and θ with the prior's score.

    ``hull``: the occlusion-aware hull on the same grid (:func:`hoi_core.estimate.hull.occlusion_hull`).
    ``category``: a category name of the prior, its index, or None (unconditional).
    Returns {"tsdf" (R³ float32, carved), "hand_pose" (45,), "history" [(step, L_prior, L_free)],
    "losses_init"/"losses" {prior_obj, prior_hand, free}, "seconds", "settings"}.
    """
    from hoi_core.geometry.grid import hand_grid
    from hoi_core.hand import limits
    from hoi_core.models.resolver import carve, free_space

    st = (settings or GuidedSettings()).check()
    cfg = model.cfg
    grid = hand_grid(cfg.res)
    phi0 = np.asarray(tsdf0, dtype=np.float32)
    if phi0.shape != grid.shape:
        raise InputError(f"prior-guided refinement: the object TSDF has shape {phi0.shape}, the prior's grid is "
                         f"{grid.shape} (the 64³ hand grid)")
    if hull.grid != grid:
        raise InputError(f"prior-guided refinement: the hull is on {hull.grid.shape}, expected the prior's grid "
                         f"{grid.shape}")
    cat = _category_index(model, category)
    t0 = time.perf_counter()
    gen = torch.Generator().manual_seed(int(seed))
    free = torch.from_numpy(free_space(hull))
    phi0_t = torch.from_numpy(phi0).clamp(-cfg.trunc, cfg.trunc)[None]
    delta = torch.zeros_like(phi0_t, requires_grad=True)
    th0 = torch.as_tensor(np.asarray(hand_pose0, np.float64).reshape(1, 45), dtype=torch.float32)
    theta = th0.clone().requires_grad_(st.refine_hand)
    be = None if betas is None else torch.as_tensor(np.asarray(betas, np.float64).reshape(1, -1), dtype=torch.float32)
    groups = [{"params": [delta], "lr": st.lr_tsdf}]
    if st.refine_hand:
        groups.append({"params": [theta], "lr": st.lr_pose})
    opt = torch.optim.Adam(groups)
    base = [g["lr"] for g in opt.param_groups]
    hist = []
    hand_fixed = None if st.refine_hand else model.hand_field(th0, be).detach()

    def x0_of(phi, th):
        hand = hand_fixed if hand_fixed is not None else model.hand_field(th, be).to(phi.dtype)
        return torch.cat([model.encode_object(phi), hand], 1)

    def free_term(phi):
        if not bool(free.any()):
            return phi.new_zeros(())
        return (torch.relu(st.free_margin - phi[0][free]) ** 2).mean() / cfg.trunc ** 2

    def score(phi, th):
        """The terms with x̂₀ averaged over fixed timesteps and noises (same draws before and after)."""
        g = torch.Generator().manual_seed(int(seed) + 1)
        x0 = x0_of(phi, th)
        parts = [sds_parts(model, x0, float(frac), cat, st.guidance, g)
                 for frac in np.linspace(st.t_min, st.t_max, 3) for _ in range(2)]
        return {"prior_obj": float(np.mean([float(o.mean()) for o, _ in parts])),
                "prior_hand": float(np.mean([float(h.mean()) for _, h in parts])), "free": float(free_term(phi))}

    with frozen_weights(model):
        with torch.no_grad():
            losses_init = score(phi0_t, th0)
        for k in range(st.steps):
            u = k / max(st.steps - 1, 1)
            for g, b in zip(opt.param_groups, base):
                g["lr"] = b * 0.5 * (1 + math.cos(math.pi * u))
            frac = st.t_max + (st.t_min - st.t_max) * u
            phi = (phi0_t + delta).clamp(-cfg.trunc, cfg.trunc)
            lo, lh = (x.mean() for x in sds_parts(model, x0_of(phi, theta), frac, cat, st.guidance, gen))
            lf = free_term(phi)
            loss = st.w_prior * (lo + lh) + st.w_free * lf + st.w_data * (delta ** 2).mean() / cfg.trunc ** 2
            if st.refine_hand:
                loss = loss + st.w_pose * ((theta - th0) ** 2).sum() + st.w_limits * limits.penalty(theta).sum()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if k % 10 == 0 or k == st.steps - 1:
                hist.append((k, float((lo + lh).detach()), float(lf.detach())))
        with torch.no_grad():
            th = torch.as_tensor(limits.clamp(theta.detach()), dtype=torch.float32)
            phi = (phi0_t + delta).clamp(-cfg.trunc, cfg.trunc)
            losses = score(phi, th)
    out = carve(phi[0].numpy(), hull)
    return {"tsdf": out.astype(np.float32), "hand_pose": th[0].double().numpy(), "history": hist,
            "losses_init": losses_init, "losses": losses,
            "seconds": time.perf_counter() - t0, "settings": asdict(st), "category": cat}


def _category_index(model, category) -> int:
    if category is None:
        return model.null_category
    if isinstance(category, (int, np.integer)):
        if not 0 <= int(category) <= model.null_category:
            raise InputError(f"prior category index {category}: expected 0..{model.null_category}")
        return int(category)
    from hoi_core.prior.sample import category_index
    return category_index(category)
