"""The canonical hand (wrist) frame ``h`` and the transforms ``wTh`` and ``cTh``.

Frame ``h`` (see docs/hand.md): origin at the wrist joint; +x from the wrist toward the
middle-finger MCP joint; +z the back of the hand (dorsal), so the palm faces -z; +y = z x x,
toward the thumb for a right hand and toward the little finger for a left hand (the left frame is
the mirror image of the right one, still right-handed). Computed from the rest joints:
z is the unit part of x x (index1 - ring1) orthogonal to x (negated for the left hand).

For the built-in hand the model's own coordinates are the ``h`` frame (``mTh`` = identity for
every betas). For MANO, ``mTh`` is the fixed transform between MANO's coordinates and ``h``.
``wTh`` = ``wTm`` @ ``mTh`` where ``wTm`` is the root rotation about the wrist plus ``transl``.
"""
from __future__ import annotations

import numpy as np


def _is_torch(x):
    return type(x).__module__.startswith("torch")


def _rest_joints(model, betas):
    """(B,16,3) rest joints from a HandModel (torch) or an arrays dict (numpy)."""
    if isinstance(model, dict):
        be = np.zeros((1, 10)) if betas is None else np.asarray(betas, dtype=np.float64).reshape(-1, 10)
        return model["joints_template"][None] + np.einsum("jck,bk->bjc", model["joint_shapedirs"], be)
    return model.rest_joints(betas)


def mTh(model, betas=None):
    """(B,4,4) the ``h`` frame in the model's rest coordinates (identity for the built-in hand)."""
    J = _rest_joints(model, betas)
    side = model["side"] if isinstance(model, dict) else model.side
    s = 1.0 if side == "right" else -1.0
    if _is_torch(J):
        import torch
        x = J[:, 4] - J[:, 0]
        x = x / x.norm(dim=-1, keepdim=True)
        z = s * torch.cross(x, J[:, 1] - J[:, 10], dim=-1)
        z = z - x * (z * x).sum(-1, keepdim=True)
        z = z / z.norm(dim=-1, keepdim=True)
        y = torch.cross(z, x, dim=-1)
        T = torch.zeros(J.shape[0], 4, 4, dtype=J.dtype, device=J.device)
    else:
        x = J[:, 4] - J[:, 0]
        x = x / np.linalg.norm(x, axis=-1, keepdims=True)
        z = s * np.cross(x, J[:, 1] - J[:, 10])
        z = z - x * (z * x).sum(-1, keepdims=True)
        z = z / np.linalg.norm(z, axis=-1, keepdims=True)
        y = np.cross(z, x)
        T = np.zeros((J.shape[0], 4, 4))
    T[:, :3, 0], T[:, :3, 1], T[:, :3, 2], T[:, :3, 3] = x, y, z, J[:, 0]
    T[:, 3, 3] = 1.0
    return T


def wTh(model, global_orient, betas=None, transl=None):
    """(B,4,4) hand frame -> world for root rotation ``global_orient`` (B,3) and ``transl`` (B,3).

    Torch inputs give a differentiable torch result; numpy inputs (with an arrays dict or a
    HandModel) give numpy.
    """
    if _is_torch(global_orient):
        import torch
        from hoi_core.hand.model import rodrigues
        go = global_orient.reshape(-1, 3)
        B = go.shape[0]
        tr = torch.zeros_like(go) if transl is None else transl.reshape(-1, 3).to(go)
        J = _rest_joints(model, betas)
        M = mTh(model, betas).to(go)
        R = rodrigues(go)
        wTm = torch.zeros(B, 4, 4, dtype=go.dtype, device=go.device)
        J0 = J[:, 0].to(go)
        wTm[:, :3, :3] = R
        wTm[:, :3, 3] = J0 + tr - (R @ J0[..., None])[..., 0]
        wTm[:, 3, 3] = 1.0
        return wTm @ M
    from hoi_core.hand.numpy_hand import rodrigues
    go = np.asarray(global_orient, dtype=np.float64).reshape(-1, 3)
    B = len(go)
    tr = np.zeros((B, 3)) if transl is None else np.asarray(transl, dtype=np.float64).reshape(-1, 3)
    if not isinstance(model, dict):
        model = model.arrays
    J = _rest_joints(model, betas)
    M = mTh(model, betas)
    R = rodrigues(go)
    wTm = np.zeros((B, 4, 4))
    wTm[:, :3, :3] = R
    wTm[:, :3, 3] = J[:, 0] + tr - np.einsum("bij,bj->bi", R, J[:, 0])
    wTm[:, 3, 3] = 1.0
    return wTm @ M


def cTh(cTw, wTh_):
    """Camera <- hand: ``cTw @ wTh`` with broadcasting ((4,4) or (B,4,4) each; (V,B,4,4) ok)."""
    return cTw @ wTh_


def inverse(T):
    """Inverse of rigid transforms (...,4,4) (numpy or torch)."""
    if _is_torch(T):
        import torch
        R = T[..., :3, :3]
        out = torch.zeros_like(T)
        Rt = R.transpose(-1, -2)
        out[..., :3, :3] = Rt
        out[..., :3, 3] = -(Rt @ T[..., :3, 3:])[..., 0]
        out[..., 3, 3] = 1.0
        return out
    T = np.asarray(T, dtype=np.float64)
    out = np.zeros_like(T)
    Rt = np.swapaxes(T[..., :3, :3], -1, -2)
    out[..., :3, :3] = Rt
    out[..., :3, 3] = -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3])
    out[..., 3, 3] = 1.0
    return out


def transform_points(T, p):
    """Apply (...,4,4) transforms to points (...,N,3)."""
    if _is_torch(T):
        return p @ T[..., :3, :3].transpose(-1, -2) + T[..., None, :3, 3]
    return np.einsum("...ij,...nj->...ni", T[..., :3, :3], p) + T[..., None, :3, 3]
