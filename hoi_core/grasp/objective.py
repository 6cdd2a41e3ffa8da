"""The grasp refinement objective (:class:`GraspObjective`, every weight, temperature and rate named)
and its optimiser (:func:`optimise`: Adam on the candidates' pose, returning an
:class:`OptimiseResult`). The terms follow iHOI / G-HOP; see :mod:`hoi_core.grasp.synthesize`."""
from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
import torch

from hoi_core.grasp.proxy import HandProxy, HandZones
from hoi_core.grasp.sdf_grid import ObjectSDF
from hoi_core.hand import limits as hand_limits


@dataclass(frozen=True)
class GraspObjective:
    """Weights (per metre or per radian of the term's unit), temperatures (m) and learning rates of
    :func:`optimise`. Recorded with each grasp in ``quality["search"]["objective"]``."""

    # Adam learning rates per parameter group, scaled by ``lr_scale``, with a cosine decay to
    # ``lr_floor`` of the start
    lr_transl: float = 2.5e-3
    lr_global_orient: float = 0.03
    lr_hand_pose: float = 0.05
    lr_scale: float = 1.0
    lr_floor: float = 0.05
    # penetration beyond ``squeeze`` (the contacts press a little so that friction can hold the
    # object): linear weight, plus a quadratic term on the depth scaled by ``penetration_sq_scale``
    squeeze: float = 0.001
    penetration_weight: float = 3.0
    penetration_sq_scale: float = 1000.0
    penetration_sq_weight: float = 1e-3
    # object surface points inside the hand proxy, beyond this depth (same weights)
    proxy_margin: float = 0.0015
    # contact: each zone's soft minimum SDF (temperature ``contact_tau``) pulled below
    # -``contact_margin`` * squeeze, weighted per zone; the pull eases in from ``reach_start`` over
    # the first ``reach_ramp`` of the iterations
    contact_tau: float = 0.002
    contact_margin: float = 0.8
    contact_weight: float = 20.0
    reach_start: float = 0.3
    reach_ramp: float = 0.5
    zone_weight_thumb_tip: float = 2.0
    zone_weight_tip: float = 1.5
    zone_weight_palm: float = 0.6
    zone_weight_other: float = 0.3
    # opposition: |sum of contact-weighted object normals| at the zones' soft closest points
    # (temperature ``point_tau``); contact weight exp(-distance / ``contact_decay``) per zone
    opposition: float = 2.0
    point_tau: float = 0.002
    contact_decay: float = 0.005
    opposition_weight_tip: float = 1.5
    opposition_weight_palm: float = 1.0
    opposition_weight_other: float = 0.5
    # support: soft maximum (temperature ``support_tau``) over the zones of the contact normal's
    # component along gravity, penalised below ``support_min``
    support_tau: float = 0.05
    support_min: float = 0.5
    # joint limits and the pull toward the initial (preset) pose
    limits_weight: float = 5.0
    prior_weight: float = 0.002
    # early stop: relative improvement below ``tol`` over the last ``stop_window`` of the steps
    # (at least ``stop_min_window``), after half of them
    tol: float = 2e-3
    stop_window: float = 0.15
    stop_min_window: int = 8

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


DEFAULT_OBJECTIVE = GraspObjective()


@dataclass
class OptimiseResult:
    """What :func:`optimise` returns: the optimised candidates (numpy, float64; the hand pose
    projected onto the joint limits) and the number of Adam steps run."""

    global_orient: np.ndarray  # (B,3)
    transl: np.ndarray  # (B,3)
    hand_pose: np.ndarray  # (B,45)
    iters: int


def _softmin(x: torch.Tensor, tau: float, dim: int = -1) -> torch.Tensor:
    return -tau * torch.logsumexp(-x / tau, dim=dim)


class _Adam:
    """Adam with per-group rates (the update of torch.optim.Adam without its import cost: the
    first torch.optim optimiser imports torch._dynamo, ~2 s per process)."""

    def __init__(self, groups, betas=(0.9, 0.999), eps=1e-8):
        self.groups = [(list(ps), lr) for ps, lr in groups]
        self.b1, self.b2, self.eps = betas[0], betas[1], eps
        self.m = [[torch.zeros_like(p) for p in ps] for ps, _ in self.groups]
        self.v = [[torch.zeros_like(p) for p in ps] for ps, _ in self.groups]
        self.t = 0

    @torch.no_grad()
    def step(self, scale: float = 1.0):
        self.t += 1
        c1 = 1 - self.b1 ** self.t
        c2 = 1 - self.b2 ** self.t
        for (ps, lr), ms, vs in zip(self.groups, self.m, self.v):
            for p, m, v in zip(ps, ms, vs):
                if p.grad is None:
                    continue
                m.mul_(self.b1).add_(p.grad, alpha=1 - self.b1)
                v.mul_(self.b2).addcmul_(p.grad, p.grad, value=1 - self.b2)
                p.sub_(lr * scale * (m / c1) / ((v / c2).sqrt() + self.eps))
                p.grad = None


def optimise(sdf: ObjectSDF, model, zones: HandZones, go, tr, hp, betas, iters: int = 200,
             side: str = "right", proxy: HandProxy | None = None, obj_points: np.ndarray | None = None,
             support=None, gravity=(0.0, 0.0, -1.0), objective: GraspObjective = DEFAULT_OBJECTIVE
             ) -> OptimiseResult:
    """Adam on (global_orient, transl, hand_pose) of the B candidates, minimising ``objective``
    (:class:`GraspObjective`); returns an :class:`OptimiseResult`.

    support: (B,) weight of the support term per candidate (0: none): the contact normals of the
    object should face against gravity somewhere (a zone in contact whose object normal points
    along gravity, i.e. the hand pushes the object up there), the condition for holding an object
    without relying on squeezing friction alone. Weighted by the zones' contact weights, soft
    maximum over the zones; penalised below ``objective.support_min``.

    Stops early when the total objective improved by less than ``objective.tol`` (relative) over
    the last 15% of the steps (at least 8), after half of them.
    """
    o = objective
    dt = torch.float32
    go = torch.tensor(go, dtype=dt, requires_grad=True)
    tr = torch.tensor(tr, dtype=dt, requires_grad=True)
    hp0 = torch.tensor(hp, dtype=dt)
    hp = hp0.clone().requires_grad_(True)
    be = torch.tensor(betas, dtype=dt)
    B = go.shape[0]
    lr = o.lr_scale
    opt = _Adam([([tr], o.lr_transl * lr), ([go], o.lr_global_orient * lr), ([hp], o.lr_hand_pose * lr)])
    names = list(zones.zones)
    zidx = [torch.as_tensor(zones.zones[k]) for k in names]
    zw = torch.tensor([o.zone_weight_thumb_tip if k.startswith("thumb_tip") else o.zone_weight_tip if k.endswith("_tip")
                       else o.zone_weight_palm if k == "palm" else o.zone_weight_other for k in names], dtype=dt)
    opp_w = torch.tensor([o.opposition_weight_tip if k.endswith("_tip") else o.opposition_weight_palm if k == "palm"
                          else o.opposition_weight_other for k in names], dtype=dt)
    P = None if obj_points is None else torch.tensor(obj_points, dtype=dt)
    sup_w = torch.zeros(B, dtype=dt) if support is None else torch.as_tensor(np.asarray(support, float), dtype=dt)
    gdir = torch.tensor(np.asarray(gravity, float) / np.linalg.norm(gravity), dtype=dt)
    window = max(o.stop_min_window, int(o.stop_window * iters))
    squeeze = o.squeeze
    hist = []
    for it in range(iters):
        out = model(global_orient=go, hand_pose=hp, betas=be, transl=tr)
        V = out.vertices
        s = sdf(V)  # (B,V)
        # penetration beyond a small squeeze depth (the contacts must press a little so that
        # friction can hold the object in simulation)
        pen = torch.relu(-s - squeeze)
        l_pen = pen.sum(1) * o.penetration_weight + (pen * o.penetration_sq_scale).pow(2).sum(1) * o.penetration_sq_weight
        zd = torch.stack([_softmin(s[:, ix], o.contact_tau) for ix in zidx], 1)  # (B,Z)
        reach = min(1.0, o.reach_start + it / (o.reach_ramp * iters))  # ease the pull in at the start
        l_con = (torch.relu(zd + o.contact_margin * squeeze) * zw).sum(1) * o.contact_weight * reach
        # opposition: normals at the zones' closest points should cancel
        zp = torch.stack([(torch.softmax(-s[:, ix] / o.point_tau, 1)[..., None] * V[:, ix]).sum(1) for ix in zidx], 1)
        nz = sdf.normals(zp)  # (B,Z,3)
        cw = torch.exp(-torch.relu(zd) / o.contact_decay) * opp_w
        l_opp = (cw[..., None] * nz).sum(1).norm(dim=-1) / (cw.sum(1) + 1e-6) * o.opposition
        # support: some contact where the object's normal points along gravity
        sup = _softmin(-(cw / opp_w) * (nz @ gdir), o.support_tau, dim=1).neg()  # soft max over the zones
        l_sup = torch.relu(o.support_min - sup) * sup_w
        if proxy is not None and obj_points is not None:
            dh = proxy(out.transforms, P)  # object surface points inside the hand proxy
            pin = torch.relu(-dh - o.proxy_margin)
            l_pen = (l_pen + pin.sum(1) * o.penetration_weight
                     + (pin * o.penetration_sq_scale).pow(2).sum(1) * o.penetration_sq_weight)
        l_lim = hand_limits.penalty(hp, side=side) * o.limits_weight
        l_prior = ((hp - hp0) ** 2).sum(1) * o.prior_weight
        loss = (l_pen + l_con + l_opp + l_sup + l_lim + l_prior).sum()
        loss.backward()
        # cosine decay of every group's rate to lr_floor of its start
        opt.step(o.lr_floor + (1 - o.lr_floor) * 0.5 * (1 + math.cos(math.pi * it / max(iters, 1))))
        hist.append(float(loss.detach()))
        if it >= iters // 2 and len(hist) > window:
            old = hist[-1 - window]
            if old - hist[-1] < o.tol * abs(old):
                break
    with torch.no_grad():
        hp_c = hand_limits.clamp(hp.detach(), side=side)
    n_done = it + 1 if iters else 0
    return OptimiseResult(global_orient=go.detach().numpy().astype(np.float64),
                          transl=tr.detach().numpy().astype(np.float64),
                          hand_pose=hp_c.numpy().astype(np.float64), iters=n_done)
