"""Joint limits, presets and the PCA pose space."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from hoi_core.hand import limits, poses


def test_presets_inside_limits():
    assert set(poses.PRESETS) >= {"flat", "spread", "fist", "pinch", "tripod", "power"}
    for name, p in poses.PRESETS.items():
        assert p.shape == (45,), name
        assert limits.within(p), name
        np.testing.assert_allclose(limits.clamp(p), p, atol=1e-12)
        assert limits.penalty(p) == pytest.approx(0.0, abs=1e-20)
    np.testing.assert_allclose(poses.PRESETS["flat"], 0.0)


def test_sampler_respects_limits_and_covers_range():
    rng = np.random.default_rng(0)
    s = limits.sample_pose(rng, 500)
    assert s.shape == (500, 45)
    assert limits.within(s).all()
    a = limits.to_anatomical(s)
    # it reaches close to both ends of each flexion range
    assert (a[..., 0].max(0) > limits.UPPER[:, 0] - 0.1).all()
    assert (a[..., 0].min(0) < limits.LOWER[:, 0] + 0.1).all()
    left = limits.sample_pose(np.random.default_rng(0), 10, side="left")
    assert limits.within(left, side="left").all()
    mild = limits.sample_pose(1, 50, scale=0.5)
    assert np.abs(limits.to_anatomical(mild)).max() <= np.abs(limits.LIMITS).max() * 0.5 + 1e-12


def test_anatomical_round_trip_and_meaning():
    a = np.random.default_rng(1).normal(size=(4, 15, 3))
    np.testing.assert_allclose(limits.to_anatomical(limits.from_anatomical(a)), a, atol=1e-12)
    # index MCP pure flexion = rotation about +y-ish axis that turns +x toward -z (the palm)
    ang = np.zeros((15, 3))
    ang[0, 0] = 0.5
    r = limits.from_anatomical(ang)[0:3]
    d = np.array([np.cos(np.deg2rad(4)), np.sin(np.deg2rad(4)), 0.0])
    from hoi_core.hand.numpy_hand import rodrigues
    assert (rodrigues(r) @ d)[2] < -0.4


def test_clamp_and_penalty_numpy_and_torch():
    rng = np.random.default_rng(2)
    wild = rng.normal(scale=2.0, size=(8, 45))
    c = limits.clamp(wild)
    assert limits.within(c).all()
    assert (limits.penalty(wild) > 0).all()
    np.testing.assert_allclose(limits.penalty(c), 0.0, atol=1e-20)
    t = torch.tensor(wild, requires_grad=True)
    pen = limits.penalty(t)
    np.testing.assert_allclose(pen.detach().numpy(), limits.penalty(wild), rtol=1e-10)
    pen.sum().backward()
    assert t.grad.abs().sum() > 0
    np.testing.assert_allclose(limits.clamp(t).detach().numpy(), c, atol=1e-12)
    # gradient descent on the penalty brings a pose back inside the limits
    x = torch.tensor(wild[:1], requires_grad=True)
    opt = torch.optim.SGD([x], lr=0.3)
    for _ in range(200):
        opt.zero_grad()
        limits.penalty(x).sum().backward()
        opt.step()
    assert limits.penalty(x.detach().numpy()) < 1e-6


def test_left_presets_mirror():
    for name in poses.PRESETS:
        l = poses.preset(name, "left")
        assert limits.within(l, side="left")
        np.testing.assert_allclose(limits.mirror_pose(l), poses.PRESETS[name])
    with pytest.raises(KeyError, match="unknown pose"):
        poses.preset("wave")


def test_fit_pca_round_trip(tmp_path):
    rng = np.random.default_rng(4)
    base = limits.sample_pose(rng, 6)
    coeff = rng.normal(size=(300, 6))
    X = coeff @ base  # 6-dimensional pose family
    pca = poses.fit_pca(X, 6)
    assert pca.components.shape == (6, 45)
    np.testing.assert_allclose(pca.components @ pca.components.T, np.eye(6), atol=1e-10)
    np.testing.assert_allclose(pca.decode(pca.encode(X)), X, atol=1e-10)
    t = torch.tensor(X[:3])
    np.testing.assert_allclose(pca.decode(pca.encode(t)).numpy(), X[:3], atol=1e-10)
    pca.save(tmp_path / "pca.npz")
    p2 = poses.PosePCA.load(tmp_path / "pca.npz")
    np.testing.assert_allclose(p2.components, pca.components)
    with pytest.raises(ValueError, match="shape"):
        poses.fit_pca(X[:, :40], 3)
    with pytest.raises(ValueError, match="n must"):
        poses.fit_pca(X, 0)
