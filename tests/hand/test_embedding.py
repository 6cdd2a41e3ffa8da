"""The articulation embedding (iHOI's joint-frame coordinates): equivariance and the hand frame."""
from __future__ import annotations

import numpy as np
import torch

from hoi_core.hand.embedding import embed_points, hand_frame_output, joint_frame_coords, pe_dim, positional_encoding
from hoi_core.hand.frames import wTh as hand_wTh
from hoi_core.hand.model import HandModel, rodrigues


def _pose(seed):
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(1, 45, generator=g) - 0.5) * 0.6


def test_moving_hand_and_points_together_leaves_the_embedding_unchanged():
    """Equivariance: a rigid motion of hand + points changes nothing; the joint frames move with the hand."""
    hm = HandModel.builtin("right", dtype=torch.float64)
    hp = _pose(0).double()
    pts_h = torch.rand(1, 200, 3, dtype=torch.float64) * 0.2 - 0.1
    ref = embed_points(pts_h, hand_frame_output(hm, hp))
    go = torch.tensor([[0.7, -1.1, 0.4]], dtype=torch.float64)
    tr = torch.tensor([[0.3, -0.2, 0.8]], dtype=torch.float64)
    out_w = hm(global_orient=go, hand_pose=hp, transl=tr)
    T = hand_wTh(hm, go, None, tr)[0]
    pts_w = pts_h @ T[:3, :3].T + T[:3, 3]
    moved = embed_points(pts_w, out_w)
    assert torch.allclose(moved, ref, atol=1e-9)
    # the embedding is not invariant to moving the points alone (it does see where the point is)
    assert (embed_points(pts_h + 0.01, hand_frame_output(hm, hp)) - ref).abs().max() > 0.05


def test_embedding_sees_articulation_and_is_zero_at_each_joint():
    hm = HandModel.builtin("right", dtype=torch.float64)
    a, b = hand_frame_output(hm, _pose(1).double()), hand_frame_output(hm, _pose(2).double())
    joints = a.joints16                                       # (1, 16, 3)
    e = embed_points(joints, a).view(1, 16, 16, 3)
    assert torch.allclose(torch.diagonal(e, dim1=1, dim2=2), torch.zeros(1, 3, 16, dtype=torch.float64), atol=1e-9)
    pts = torch.rand(1, 50, 3, dtype=torch.float64) * 0.1
    assert (embed_points(pts, a) - embed_points(pts, b)).abs().max() > 0.01


def test_builtin_hand_frame_output_is_the_model_at_zero_root():
    hm = HandModel.builtin("left")
    hp = _pose(3)
    a = hand_frame_output(hm, hp)
    b = hm(hand_pose=hp)
    assert torch.allclose(a.vertices, b.vertices)


def test_joint_frame_coords_by_hand_and_positional_encoding():
    R = rodrigues(torch.tensor([[[0.0, 0.0, np.pi / 2]] * 16]))          # 90° about z
    o = torch.zeros(1, 16, 3)
    o[0, 3] = torch.tensor([1.0, 0, 0])
    p = torch.tensor([[[1.0, 1.0, 0.0]]])
    c = joint_frame_coords(p, R, o, scale=1.0).view(16, 3)
    assert torch.allclose(c[0], torch.tensor([1.0, -1.0, 0.0]), atol=1e-6)      # Rᵀ (1, 1, 0)
    assert torch.allclose(c[3], torch.tensor([1.0, 0.0, 0.0]), atol=1e-6)       # Rᵀ (0, 1, 0)
    x = torch.rand(4, 3)
    pe = positional_encoding(x, 3)
    assert pe.shape == (4, pe_dim(3)) and torch.equal(pe[:, :3], x)
    assert torch.allclose(pe[:, 3:6], torch.sin(np.pi * x))
