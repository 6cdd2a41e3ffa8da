"""Grasp proposals from the G-HOP prior by score distillation (thesis §7.3; docs/ghop.md).

For an object mesh and its category, ``B`` candidates are optimised jointly over the hand articulation θ (45)
and the object-to-hand transform ``hTo`` (axis-angle r, translation t):

1. the object's SDF (:class:`hoi_core.grasp.sdf_grid.ObjectSDF`, object frame) is resampled at the cell centres
   of the 64³ hand grid mapped into the object frame, ``p_o = Rᵀ (p_h − t)`` — trilinear, so differentiable in
   (r, t) — truncated and encoded by the prior's autoencoder; θ gives the skeletal-field channels; together they
   are the interaction grid x₀(θ, r, t);
2. **SDS** (DreamFusion, in x₀ form as G-HOP's ``models/sd.py``): a timestep t ~ U[t_lo, t_hi] (annealed from
   ``t_max`` to ``t_min`` over the steps), noise ε, x_t = √ᾱ x₀ + √(1−ᾱ) ε; the prior's guided x̂₀(x_t) is held
   fixed and the loss ``w_obj ‖z − x̂₀_z‖² + w_hand ‖h − x̂₀_h‖²`` is minimised by Adam (its gradient is the SDS
   gradient, the UNet's Jacobian left out), plus a joint-limit penalty;
3. **ranking**: the prior's loss averaged over ``rank_t`` timesteps × ``rank_noises`` noises (no gradient) —
   lower means the prior finds the pair more typical; G-HOP ranks by the mean SDS loss over t = 0..99 × 5.

The result is a set of candidate poses in the object frame (``global_orient``, ``transl``, ``hand_pose``), an
initialisation family of :func:`hoi_core.grasp.synthesize_grasps` (``init="ghop"``): the project's own
optimisation, exact scoring and simulation then run on them unchanged.
"""
from __future__ import annotations

import contextlib
import math
from dataclasses import dataclass

import numpy as np
import torch

from hoi_core.errors import InputError
from hoi_core.hand.model import rodrigues


@dataclass
class SDSSettings:
    steps: int = 50                  # G-HOP: 500 (GPU); ~1.2 s per step for 8 candidates on one CPU core
    lr_pose: float = 2e-2            # θ (rad)
    lr_rot: float = 1e-2             # r (rad)
    lr_trans: float = 2e-3           # t (m)
    guidance: float = 4.0            # G-HOP: CFG 4
    t_max: float = 0.75              # fraction of the diffusion steps at the first SDS step
    t_min: float = 0.2               # ... and at the last
    w_hand: float = 1.0
    w_obj: float = 1.0
    w_limits: float = 1.0
    init_offset: float = 0.02        # m: σ of the object centre around the palm centre at the start
    rank_t: tuple = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
    rank_noises: int = 2

    def check(self) -> "SDSSettings":
        if self.steps < 1:
            raise InputError(f"SDS steps must be >= 1, got {self.steps}")
        if not 0 < self.t_min <= self.t_max < 1:
            raise InputError(f"SDS needs 0 < t_min <= t_max < 1, got {self.t_min}, {self.t_max}")
        if self.guidance < 0:
            raise InputError(f"SDS guidance must be >= 0, got {self.guidance}")
        return self


PALM_CENTRE_H = np.array([0.045, 0.0, -0.015])   # hand frame (m): between wrist and knuckles, palm side


class InteractionEnergy:
    """x₀(θ, r, t) of one object for B candidates and the prior's SDS / ranking losses on it."""

    def __init__(self, model, sdf, category: int):
        self.model, self.sdf, self.cat = model, sdf, int(category)
        cfg = model.cfg
        from hoi_core.geometry.grid_torch import voxel_centres_n
        self.points_h = voxel_centres_n(cfg.res) * (cfg.grid_side / 2) + torch.tensor(cfg.grid_center)

    def tsdf(self, r: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """(B, R, R, R) object TSDF (metres) in the hand frame of each candidate (hTo = [R(r), t])."""
        cfg = self.model.cfg
        R = rodrigues(r)
        p = (self.points_h[None] - t[:, None]) @ R            # Rᵀ (p − t), rows
        s = self.sdf(p).reshape(r.shape[0], cfg.res, cfg.res, cfg.res)
        return s.clamp(-cfg.trunc, cfg.trunc)

    def x0(self, theta, r, t, betas=None) -> torch.Tensor:
        z = self.model.encode_object(self.tsdf(r, t))
        h = self.model.hand_field(theta, betas).to(z)
        return torch.cat([z, h], 1)

    def sds_loss(self, x0: torch.Tensor, frac: float, guidance: float, w_obj: float, w_hand: float,
                 generator=None) -> torch.Tensor:
        """(B,) SDS losses at timestep ``frac`` · T (x̂₀ held fixed)."""
        d_obj, d_hand = sds_parts(self.model, x0, frac, self.cat, guidance, generator)
        return w_obj * d_obj + w_hand * d_hand

    @torch.no_grad()
    def rank_loss(self, x0: torch.Tensor, st: SDSSettings, generator=None) -> torch.Tensor:
        """(B,) mean prior loss over ``rank_t`` × ``rank_noises`` (lower: more typical for the prior)."""
        tot = torch.zeros(x0.shape[0])
        n = 0
        for frac in st.rank_t:
            for _ in range(st.rank_noises):
                tot += self.sds_loss(x0, frac, st.guidance, st.w_obj, st.w_hand, generator)
                n += 1
        return tot / n


@contextlib.contextmanager
def frozen_weights(model):
    """The model's parameters without gradients inside the block (restored after): score distillation
    optimises the inputs, never the prior."""
    frozen = [(q, q.requires_grad) for q in model.parameters()]
    for q, _ in frozen:
        q.requires_grad_(False)
    try:
        yield
    finally:
        for q, req in frozen:
            q.requires_grad_(req)


def sds_parts(model, x0: torch.Tensor, frac: float, category: int, guidance: float,
              generator=None) -> tuple[torch.Tensor, torch.Tensor]:
    """The SDS terms of interaction grids x0 (B, C, L³) at timestep ``frac`` · T: ((B,) object-latent
    part, (B,) hand part) of ‖x0 − x̂₀‖², the guided x̂₀(x_t) of the prior held fixed (no gradient)."""
    B = x0.shape[0]
    T = model.cfg.timesteps
    tt = torch.full((B,), min(T - 1, max(0, int(round(frac * (T - 1))))), dtype=torch.long)
    noise = torch.randn(x0.shape, generator=generator)
    if category == model.null_category:
        guidance = 1.0                    # unconditional already: no second pass
    with torch.no_grad():
        x_t = model.diffusion.q_sample(x0.detach(), tt, noise)
        x0_hat = model.clamp_x0(model.predict(x_t, tt, torch.full((B,), category, dtype=torch.long), guidance)[0])
    d = (x0 - x0_hat) ** 2
    zc = model.cfg.z_channels
    return d[:, :zc].mean(dim=(1, 2, 3, 4)), d[:, zc:].mean(dim=(1, 2, 3, 4))


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """(n, 3) axis-angle vectors of uniformly random rotations."""
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q *= np.sign(q[:, :1] + 1e-12)
    ang = 2 * np.arccos(np.clip(q[:, 0], -1, 1))
    axis = q[:, 1:] / np.maximum(np.linalg.norm(q[:, 1:], axis=1, keepdims=True), 1e-12)
    return axis * ang[:, None]


def object_centre(vertices: np.ndarray) -> np.ndarray:
    return 0.5 * (vertices.min(0) + vertices.max(0))


def propose(model, vertices, faces, category: str | None, n: int, rng: np.random.Generator,
            settings: SDSSettings | None = None, mean_pose=None, sdf=None, betas=None, generator=None) -> dict:
    """SDS over ``n`` candidates; returns numpy arrays in the object frame and the ranking losses:
    {"hTo" (n,4,4), "hand_pose" (n,45), "rank_loss" (n,), "sds_loss" (n,) at the end, "history" [(step, mean)]}."""
    from hoi_core.grasp.sdf_grid import ObjectSDF
    from hoi_core.prior.sample import category_index

    st = (settings or SDSSettings()).check()
    ci = model.null_category if category is None else category_index(category)   # None: unconditional
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    sdf = sdf if sdf is not None else ObjectSDF(v, f)
    energy = InteractionEnergy(model, sdf, ci)
    gen = generator if generator is not None else torch.Generator().manual_seed(int(rng.integers(2**31)))
    r0 = random_rotations(rng, n)
    # the object's centre (rotated) lands near the palm centre: t = c_h − R c_o
    from scipy.spatial.transform import Rotation
    c_o = object_centre(v)
    c_h = PALM_CENTRE_H + rng.normal(0.0, st.init_offset, (n, 3))
    t0 = c_h - Rotation.from_rotvec(r0).apply(c_o)
    mp = np.zeros(45) if mean_pose is None else np.asarray(mean_pose, np.float64).reshape(45)
    theta = torch.tensor(np.broadcast_to(mp, (n, 45)).copy(), dtype=torch.float32, requires_grad=True)
    r = torch.tensor(r0, dtype=torch.float32, requires_grad=True)
    t = torch.tensor(t0, dtype=torch.float32, requires_grad=True)
    be = None if betas is None else torch.as_tensor(np.broadcast_to(betas, (n, 10)).copy(), dtype=torch.float32)
    opt = torch.optim.Adam([{"params": [theta], "lr": st.lr_pose}, {"params": [r], "lr": st.lr_rot},
                            {"params": [t], "lr": st.lr_trans}])
    base = [g["lr"] for g in opt.param_groups]
    hist = []
    model.eval()
    with frozen_weights(model):          # gradients flow to θ, r, t only (no weight gradients to compute)
        return _run(model, energy, st, opt, base, theta, r, t, be, gen, hist)


def _run(model, energy, st, opt, base, theta, r, t, be, gen, hist) -> dict:
    from hoi_core.hand import limits

    for k in range(st.steps):
        u = k / max(st.steps - 1, 1)
        for g, b in zip(opt.param_groups, base):               # cosine decay (G-HOP's grasp_syn.py)
            g["lr"] = b * 0.5 * (1 + math.cos(math.pi * u))
        frac = st.t_max + (st.t_min - st.t_max) * u
        x0 = energy.x0(theta, r, t, be)
        loss = energy.sds_loss(x0, frac, st.guidance, st.w_obj, st.w_hand, gen)
        total = loss.sum() + st.w_limits * limits.penalty(theta).sum()
        opt.zero_grad(set_to_none=True)
        total.backward()
        opt.step()
        if k % 10 == 0 or k == st.steps - 1:
            hist.append((k, float(loss.detach().mean())))
    with torch.no_grad():
        theta_c = torch.as_tensor(limits.clamp(theta.detach()), dtype=torch.float32)
        x0 = energy.x0(theta_c, r.detach(), t.detach(), be)
        rank = energy.rank_loss(x0, st, gen)
        final = energy.sds_loss(x0, 0.5, st.guidance, st.w_obj, st.w_hand, gen)
    R = rodrigues(r.detach()).double().numpy()
    hTo = np.tile(np.eye(4), (len(R), 1, 1))
    hTo[:, :3, :3] = R
    hTo[:, :3, 3] = t.detach().double().numpy()
    return {"hTo": hTo, "hand_pose": theta_c.double().numpy(), "rank_loss": rank.double().numpy(),
            "sds_loss": final.double().numpy(), "history": hist}


def to_object_frame(hTo: np.ndarray, J0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(global_orient, transl) of the hand posed in the object frame for hTo (4,4) (rotation about the wrist J0,
    as :func:`hoi_core.grasp.synthesize._oTh`)."""
    from scipy.spatial.transform import Rotation

    oTh = np.linalg.inv(hTo)
    R, p = oTh[:3, :3], oTh[:3, 3]
    return Rotation.from_matrix(R).as_rotvec(), p - J0 + R @ J0
