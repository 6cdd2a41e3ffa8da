"""Hand frame transforms and the G-HOP skeletal field round trip."""
from __future__ import annotations

import numpy as np
import torch

from hoi_core.geometry.grid import hand_grid
from hoi_core.hand import HandModel, frames, limits, numpy_hand
from hoi_core.hand.skeletal import field_joints, fit_pose_to_field, skeletal_field


def test_builtin_frame_is_model_frame():
    m = HandModel.builtin(dtype=torch.float64)
    be = torch.tensor(np.random.default_rng(0).normal(size=(3, 10)))
    np.testing.assert_allclose(frames.mTh(m, be).numpy(), np.broadcast_to(np.eye(4), (3, 4, 4)),
                               atol=1e-12)
    left = HandModel.builtin("left", dtype=torch.float64)
    np.testing.assert_allclose(frames.mTh(left)[0].numpy(), np.eye(4), atol=1e-12)


def test_wTh_maps_hand_frame_to_world():
    rng = np.random.default_rng(1)
    m = HandModel.builtin(dtype=torch.float64)
    go, tr, be = rng.normal(size=(2, 3)), rng.normal(size=(2, 3)), rng.normal(size=(2, 10))
    hp = limits.sample_pose(rng, 2)
    T = lambda x: torch.tensor(x)  # noqa: E731
    world = m(T(go), T(hp), T(be), T(tr)).vertices
    local = m(None, T(hp), T(be), None).vertices  # frame h (no root pose)
    W = frames.wTh(m, T(go), T(be), T(tr))
    torch.testing.assert_close(frames.transform_points(W, local), world, atol=1e-10, rtol=0)
    # numpy path (arrays dict) gives the same
    Wn = frames.wTh(numpy_hand.builtin_arrays(), go, be, tr)
    np.testing.assert_allclose(Wn, W.numpy(), atol=1e-12)
    # the palm faces -z of h: the palm centre's normal direction
    R = W[0, :3, :3].numpy()
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) > 0
    # cTh = cTw @ wTh, inverse round trip
    cTw = np.eye(4)
    cTw[:3, 3] = (0.0, 0.0, 0.5)
    C = frames.cTh(cTw, Wn)
    np.testing.assert_allclose(C[:, :3, 3], Wn[:, :3, 3] + [0, 0, 0.5])
    np.testing.assert_allclose(frames.inverse(C) @ C, np.broadcast_to(np.eye(4), C.shape), atol=1e-12)


def test_skeletal_field_values():
    g = hand_grid(16)
    J = np.random.default_rng(2).normal(scale=0.05, size=(2, 20, 3))
    H = skeletal_field(J, g)
    assert H.shape == (2, 20, 16, 16, 16)
    P = g.points()
    i, j, k = 3, 7, 11
    np.testing.assert_allclose(H[1, 5, i, j, k], np.sum((P[i, j, k] - J[1, 5]) ** 2))
    Ht = skeletal_field(torch.tensor(J), g, clip=0.01)
    assert float(Ht.max()) <= 0.01


def test_moments_objective_equals_dense():
    m = HandModel.builtin(dtype=torch.float64)
    g = hand_grid(16)
    hp = torch.tensor(limits.sample_pose(np.random.default_rng(3), 1))
    F = skeletal_field(field_joints(m, m(hand_pose=hp)), g)
    a = fit_pose_to_field(F, g, m, steps=3, polish=0, method="moments")
    b = fit_pose_to_field(F, g, m, steps=3, polish=0, method="dense")
    torch.testing.assert_close(a.hand_pose, b.hand_pose, atol=1e-9, rtol=1e-6)
    torch.testing.assert_close(a.loss, b.loss, atol=1e-12, rtol=1e-6)


def test_fit_pose_to_field_recovers_joints():
    """Random poses within the limits -> field (32^3) -> pose: joints within 3 mm."""
    m = HandModel.builtin()
    g = hand_grid(32)
    hp = torch.tensor(limits.sample_pose(np.random.default_rng(4), 2), dtype=torch.float32)
    out = m(hand_pose=hp)
    F = skeletal_field(field_joints(m, out), g)
    fit = fit_pose_to_field(F, g, m, steps=300)
    err = (fit.joints - out.joints.double()).norm(dim=-1)
    assert float(err.max()) < 0.003, err.max(1).values
    assert fit.hand_pose.shape == (2, 45) and fit.steps == 300
