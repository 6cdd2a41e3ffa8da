"""hoi_core.geometry.transforms is the one numpy home of Rodrigues, look-at and the rigid check;
hoi_core.scene.spec keeps standard-library twins (it must stay stdlib). The twins agree exactly."""
import math

import numpy as np
import pytest

from hoi_core import result as R
from hoi_core.data import check
from hoi_core.geometry import transforms as T
from hoi_core.hand import numpy_hand
from hoi_core.scene import spec as S


def _cases(n=400, seed=0):
    rng = np.random.default_rng(seed)
    for i in range(n):
        eye = rng.normal(size=3) * rng.choice([0.05, 1.0, 20.0])
        target = rng.normal(size=3)
        up = [(0.0, 0.0, 1.0), (0.0, 1.0, 0.0), tuple(rng.normal(size=3))][i % 3]
        if i % 40 == 0:  # looking straight along up: the fallback reference axis
            target = eye + np.array([0.0, 0.0, rng.choice([-2.0, 3.0])])
            up = (0.0, 0.0, 1.0)
        yield eye, target, up


def test_look_at_equals_spec_stdlib_twin_to_the_last_bit():
    for eye, target, up in _cases():
        ref = np.asarray(S.look_at_cTw([float(v) for v in eye], [float(v) for v in target],
                                       [float(v) for v in up]))
        got = T.look_at_cTw(eye, target, up)
        assert np.array_equal(got, ref), (eye, target, up)
        assert T.is_rigid(got)


def test_look_at_convention_and_roll():
    cTw = T.look_at_cTw([0.0, -2.0, 0.0], [0.0, 0.0, 0.0])
    np.testing.assert_allclose(T.apply(cTw, [0.0, 0.0, 0.0]), [0.0, 0.0, 2.0], atol=1e-15)  # z forward
    assert T.apply(cTw, [0.0, 0.0, 1.0])[1] < 0  # world up is image up (y down)
    assert T.apply(cTw, [1.0, 0.0, 0.0])[0] > 0  # x right
    rolled = T.look_at_cTw([0.0, -2.0, 0.0], [0.0, 0.0, 0.0], roll_deg=90.0)
    # rolling about the optical axis moves image-up to image-right (the Rz(roll) @ cTw convention)
    np.testing.assert_allclose(T.apply(rolled, [0.0, 0.0, 1.0])[:2], [1.0, 0.0], atol=1e-12)
    with pytest.raises(ValueError):
        T.look_at_cTw([1.0, 2.0, 3.0], [1.0, 2.0, 3.0])


def test_one_rigid_tolerance_and_checks_agree():
    assert S.RIGID_TOL == T.RIGID_TOL
    rng = np.random.default_rng(3)
    for i in range(200):
        M = T.make(T.rodrigues(rng.normal(size=3)), rng.normal(size=3))
        eps = [0.0, 0.5, 0.9, 1.1, 2.0, 50.0][i % 6] * T.RIGID_TOL
        where = i % 3
        if where == 0:
            M[3, 2] += eps
        elif where == 1:
            M[:3, :3] += np.diag([eps, 0.0, 0.0]) @ M[:3, :3] / max(1.0, 1.0)
        else:
            M[:3, :3] *= 1.0 + eps / 2
        try:
            S._rigid(M.tolist(), "m")
            spec_ok = True
        except S.SpecError:
            spec_ok = False
        assert T.is_rigid(M) == spec_ok == check._rigid(M), (i, eps, where)
        try:
            R._rigid(M, "m")
            result_ok = True
        except Exception:
            result_ok = False
        assert result_ok == spec_ok, (i, eps, where)
    mirror = np.diag([1.0, 1.0, -1.0, 1.0])
    assert not T.is_rigid(mirror) and not check._rigid(mirror)
    assert not T.is_rigid(np.full((4, 4), np.nan)) and not T.is_rigid(np.eye(2))
    assert T.is_rigid(T.rodrigues([0.1, 0.2, 0.3])) and not T.is_rigid(2 * np.eye(3))  # a 3x3 rotation


def test_rodrigues_batched_and_one_copy():
    rng = np.random.default_rng(1)
    r = rng.normal(size=(5, 16, 3))
    Rb = T.rodrigues(r)
    assert Rb.shape == (5, 16, 3, 3)
    for idx in [(0, 0), (4, 15), (2, 7)]:
        np.testing.assert_array_equal(Rb[idx], T.rodrigues(r[idx]))
        th = np.linalg.norm(r[idx])
        k = r[idx] / th
        K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        np.testing.assert_allclose(Rb[idx], np.eye(3) + math.sin(th) * K + (1 - math.cos(th)) * K @ K,
                                   atol=1e-12)
    np.testing.assert_array_equal(T.rodrigues(np.zeros(3)), np.eye(3))
    assert numpy_hand.rodrigues is T.rodrigues
    for v in r.reshape(-1, 3)[:20]:
        np.testing.assert_allclose(T.axis_angle_to_matrix(v), T.rodrigues(v), atol=1e-14)
    np.testing.assert_array_equal(T.axis_angle_to_matrix([0.0, 1e-13, 0.0]), np.eye(3))
    torch = pytest.importorskip("torch")
    from hoi_core.hand.model import rodrigues as torch_rodrigues

    np.testing.assert_allclose(torch_rodrigues(torch.tensor(r)).numpy(), Rb, atol=1e-14)
