"""Articulation embedding: points expressed in the local frame of every hand joint (iHOI §4.3).

iHOI conditions its object SDF on the hand by writing the query point ``x`` in the coordinate frame of
each of the 16 skinning joints: ``x_j = R_jᵀ (x − o_j) / scale``, with ``R_j`` the joint's global
rotation and ``o_j`` its posed position (both from :class:`~hoi_core.hand.model.HandOutput`:
``transforms[..., :3, :3]`` and ``joints16``). The 48 numbers say where the point is relative to every
bone, so the decoder sees the articulation without a learned pose code, and the embedding is
*equivariant*: moving hand and point together by any rigid motion leaves it unchanged (tested).

One function, shared by iHOI's decoder (:mod:`hoi_core.models.ihoi`) and G-HOP's interaction field.

:func:`hand_frame_output` runs a hand model in the hand frame ``h`` (docs/hand.md): zero root
rotation and translation, then ``hTm`` (identity for the built-in hand, a fixed transform for MANO),
so the embedding only depends on the 45-D articulation and the shape, never on the wrist pose.
:func:`positional_encoding` is NeRF's sinusoidal encoding, applied to the point alone (as iHOI does).
"""
from __future__ import annotations

import math

import torch

#: metres per unit of the joint-frame coordinates (iHOI normalises its frame by 0.2 m; the project's
#: hand grid is 0.32 m wide, so 0.1 m keeps the coordinates of grid points within about ±3)
JOINT_SCALE = 0.1
N_JOINTS = 16


def joint_frames(out) -> tuple[torch.Tensor, torch.Tensor]:
    """(rotations (B, 16, 3, 3), origins (B, 16, 3)) of the joints of a :class:`HandOutput`."""
    return out.transforms[..., :3, :3], out.joints16


def joint_frame_coords(points: torch.Tensor, rotations: torch.Tensor, origins: torch.Tensor,
                       scale: float = JOINT_SCALE) -> torch.Tensor:
    """Points (B, P, 3) in each joint's frame → (B, P, 16·3), ``R_jᵀ (x − o_j) / scale``.

    ``points``, ``rotations`` and ``origins`` must be in one frame (world, hand frame, ...)."""
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"points must be (B, P, 3), got {tuple(points.shape)}")
    B, P, _ = points.shape
    d = points[:, :, None, :] - origins[:, None, :, :]                  # (B, P, J, 3)
    local = torch.einsum("bjik,bpji->bpjk", rotations, d)               # Rᵀ d
    return (local / scale).reshape(B, P, -1)


def embed_points(points: torch.Tensor, out, scale: float = JOINT_SCALE) -> torch.Tensor:
    """:func:`joint_frame_coords` of ``points`` for the joints of ``out`` (a HandOutput)."""
    R, o = joint_frames(out)
    return joint_frame_coords(points, R.to(points.dtype), o.to(points.dtype), scale)


def hand_frame_output(model, hand_pose: torch.Tensor, betas: torch.Tensor | None = None):
    """The hand posed by ``hand_pose`` (B, 45) in the hand frame ``h`` (a HandOutput whose vertices,
    joints and joint transforms are all in ``h``)."""
    from hoi_core.hand.frames import mTh
    from hoi_core.hand.model import HandOutput

    dt = model.template.dtype
    hp = hand_pose.to(dt)
    be = None if betas is None else betas.to(dt)
    out = model(hand_pose=hp, betas=be)
    if getattr(model, "name", "") == "builtin":
        return out                           # the built-in hand's coordinates are the h frame
    B = hp.shape[0]
    M = mTh(model, be if be is not None else torch.zeros(B, 10, dtype=dt, device=hp.device))
    hTm = torch.linalg.inv(M)
    R, t = hTm[:, :3, :3], hTm[:, :3, 3]
    ap = lambda x: x @ R.transpose(1, 2) + t[:, None]  # noqa: E731
    T = hTm[:, None] @ out.transforms
    return HandOutput(ap(out.vertices), ap(out.joints), ap(out.joints16), T, out.full_pose)


def positional_encoding(x: torch.Tensor, n_freqs: int) -> torch.Tensor:
    """(…, 3) → (…, 3 + 6·n_freqs): x, sin(2^k π x), cos(2^k π x) for k < n_freqs."""
    if n_freqs <= 0:
        return x
    f = (2.0 ** torch.arange(n_freqs, dtype=x.dtype, device=x.device)) * math.pi
    a = x[..., None, :] * f[:, None]                                     # (…, n, 3)
    return torch.cat([x, torch.sin(a).flatten(-2), torch.cos(a).flatten(-2)], -1)


def pe_dim(n_freqs: int) -> int:
    return 3 + 6 * max(0, int(n_freqs))
