"""G-HOP's skeletal distance field and pose recovery from it.

``skeletal_field(joints, grid)`` -> (B, J, D, D, D): the squared distance (m^2) from every grid
sample to each joint, in the hand frame (``grid`` is a :class:`hoi_core.geometry.grid.GridSpec`,
by default the project's hand grid). G-HOP (thesis Ch. 7) uses 15 channels at 16^3; its released
code uses the 20 non-wrist keypoints, which :func:`field_joints` gives by default.

``fit_pose_to_field(field, grid, model)`` recovers ``hand_pose`` (and optionally ``betas``) by
Adam on  sum_j mean_x((H(theta) - field)^2) / side^4 + reg * ||theta||^2 (thesis: Adam, lr 1e-2,
1000 steps, w = 1e-5 in its own units; here the default reg is 1e-8: with the data term
normalised by the grid side, larger values bias the joints by ~1 mm). The hand's global pose is the identity (the field lives in frame h).

Speed: for an unclipped field the data term is a polynomial in the joint positions whose
coefficients are moments of the target field over the grid (mean f^2, mean f x, mean f with
f = |x|^2 - field, and the grid's mean x and x x^T). ``method="moments"`` (default) evaluates
exactly that polynomial in float64, so each Adam step costs O(J) instead of O(J D^3); the
objective is the same. ``method="dense"`` builds the field every step (needed for clipped fields).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

WHICH = ("keypoints20", "joints15", "keypoints21")


def _grid(grid):
    if grid is None:
        from hoi_core.geometry.grid import hand_grid
        return hand_grid(32)
    return grid


def grid_points(grid, dtype=torch.float32, device=None) -> torch.Tensor:
    """(D,D,D,3) sample positions of ``grid`` as a tensor."""
    return torch.as_tensor(_grid(grid).points(), dtype=dtype, device=device)


def skeletal_field(joints, grid=None, clip: float | None = None):
    """(B,J,3) joints in the hand frame -> (B,J,D,D,D) squared distances (m^2).

    Numpy in, numpy out; torch in, torch out (differentiable). ``clip`` (m^2) caps the values as
    G-HOP's code does (None: no cap).
    """
    is_np = not isinstance(joints, torch.Tensor)
    J = torch.as_tensor(np.asarray(joints) if is_np else joints)
    if J.ndim == 2:
        J = J[None]
    if J.ndim != 3 or J.shape[-1] != 3:
        raise ValueError(f"joints must have shape (B,J,3), got {tuple(J.shape)}")
    P = grid_points(grid, dtype=J.dtype, device=J.device)
    D = P.shape[0]
    d = P.reshape(1, 1, -1, 3) - J[:, :, None, :]
    H = (d * d).sum(-1).reshape(J.shape[0], J.shape[1], D, D, D)
    if clip is not None:
        H = H.clamp(max=clip)
    return H.numpy() if is_np else H


def field_joints(model, out, which: str = "keypoints20"):
    """The joints a field is built from, in the hand frame, from a model output
    (a HandOutput or the (joints16, keypoints21) pair of ``HandModel.keypoints``)."""
    from hoi_core.hand import frames
    if which not in WHICH:
        raise ValueError(f"which must be one of {WHICH}, got {which!r}")
    j16, j21 = (out.joints16, out.joints) if hasattr(out, "joints16") else out
    j = j21 if which != "joints15" else j16[:, 1:]
    if which == "keypoints20":
        j = j[:, 1:]
    if model.name != "builtin":  # MANO coordinates -> frame h
        hTm = frames.inverse(frames.mTh(model))
        j = frames.transform_points(hTm.to(j), j)
    return j


@dataclass
class FieldFit:
    hand_pose: torch.Tensor   # (B,45)
    betas: torch.Tensor       # (B,10)
    joints: torch.Tensor      # (B,21,3) in frame h
    loss: torch.Tensor        # (B,) final data term
    steps: int


def fit_pose_to_field(field, grid=None, model=None, steps: int = 1000, lr: float = 1e-2,
                      reg: float = 1e-8, which: str = "keypoints20", betas=None,
                      fit_betas: bool = False, init=None, tol: float = 0.0,
                      method: str = "moments", polish: int = 100, clip: float | None = None) -> FieldFit:
    """Recover hand_pose (B,45) from a skeletal field (B,J,D,D,D) by Adam (see module doc).

    ``betas`` fixes the shape (default zeros) unless ``fit_betas``; ``init`` (B,45) starts the
    search (default: flat hand). ``tol`` > 0 stops early once the largest per-sample loss changes
    by less than ``tol`` (relative) over 50 steps. ``polish`` LBFGS iterations follow the Adam
    steps (0 turns it off): Adam at lr 1e-2 is still ~3 mm off after 1000 steps on hard poses.
    """
    from hoi_core.hand.model import HandModel
    model = HandModel.builtin() if model is None else model
    target = torch.as_tensor(np.asarray(field)) if not isinstance(field, torch.Tensor) else field
    target = target.to(model.template.dtype)
    if target.ndim != 5:
        raise ValueError(f"field must have shape (B,J,D,D,D), got {tuple(target.shape)}")
    B = target.shape[0]
    g = _grid(grid)
    if target.shape[2:] != g.shape:
        raise ValueError(f"field grid {tuple(target.shape[2:])} does not match grid {g.shape}")
    scale = 1.0 / g.side ** 4
    if method not in ("moments", "dense"):
        raise ValueError(f"method must be 'moments' or 'dense', got {method!r}")
    if clip is not None and method != "dense":
        raise ValueError("a clipped field needs method='dense'")
    dt = torch.float64 if method == "moments" else model.template.dtype
    if method == "moments":
        model = model.to(torch.float64) if model.template.dtype != torch.float64 else model
        P = grid_points(g, dtype=torch.float64).reshape(-1, 3)
        T = target.to(torch.float64).reshape(B, target.shape[1], -1)
        f = (P * P).sum(-1) - T                       # (B,J,N)
        m_ff = (f * f).mean(-1)                        # (B,J)
        m_fx = f @ P / P.shape[0]                      # (B,J,3)
        m_f = f.mean(-1)
        m_x = P.mean(0)
        M_xx = P.T @ P / P.shape[0]

        def data_term(J):
            s = (J * J).sum(-1)
            val = (m_ff - 4 * (J * m_fx).sum(-1) + 2 * s * m_f
                   + 4 * ((J @ M_xx) * J).sum(-1) - 4 * s * (J @ m_x) + s * s)
            return val.sum(-1) * scale
    else:
        def data_term(J):
            H = skeletal_field(J, g, clip=clip)
            return ((H - target) ** 2).mean(dim=(2, 3, 4)).sum(-1) * scale

    pose = torch.zeros(B, 45, dtype=dt) if init is None else torch.as_tensor(init, dtype=dt).clone()
    pose.requires_grad_(True)
    be = torch.zeros(B, 10, dtype=dt) if betas is None else torch.as_tensor(betas, dtype=dt).clone()
    be.requires_grad_(fit_betas)
    params = [pose] + ([be] if fit_betas else [])
    opt = torch.optim.Adam(params, lr=lr)
    hist = []
    step = 0
    for step in range(1, steps + 1):
        opt.zero_grad()
        J = field_joints(model, model.keypoints(pose, be), which)
        if J.shape[1] != target.shape[1]:
            raise ValueError(f"field has {target.shape[1]} channels, '{which}' gives {J.shape[1]}")
        data = data_term(J)
        loss = data.sum() + reg * (pose ** 2).sum() + (reg * (be ** 2).sum() if fit_betas else 0)
        loss.backward()
        opt.step()
        if tol > 0:
            hist.append(float(data.detach().max()))
            if len(hist) > 50 and abs(hist[-51] - hist[-1]) <= tol * max(hist[-51], 1e-30):
                break
    if polish > 0:  # quasi-Newton refinement (G-HOP's released code fits with LBFGS)
        lb = torch.optim.LBFGS(params, lr=1.0, max_iter=polish, history_size=50,
                               tolerance_grad=1e-14, tolerance_change=1e-16,
                               line_search_fn="strong_wolfe")

        def closure():
            lb.zero_grad()
            d = data_term(field_joints(model, model.keypoints(pose, be), which))
            ls = d.sum() + reg * (pose ** 2).sum() + (reg * (be ** 2).sum() if fit_betas else 0)
            ls.backward()
            return ls
        lb.step(closure)
    with torch.no_grad():
        out = model.keypoints(pose, be)
        data = data_term(field_joints(model, out, which))
        j = field_joints(model, out, "keypoints21")
    return FieldFit(pose.detach(), be.detach(), j, data, step)
