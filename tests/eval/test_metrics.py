"""Metrics under the GF / hand-frame protocols: analytic cases, ICP, failures."""

import numpy as np
import pytest
import trimesh

from hoi_core.eval import metrics as M
from hoi_core.geometry.sampling import sample_surface


def sphere(r, c=(0, 0, 0), sub=4):
    m = trimesh.creation.icosphere(subdivisions=sub, radius=r)
    m.apply_translation(c)
    return m.vertices, m.faces


def test_concentric_spheres_chamfer_and_fscore():
    # radii 5 cm and 5.3 cm: every NN distance is ~3 mm -> CD = 2 * 0.3² = 0.18 cm²
    a, b = sphere(0.05), sphere(0.053)
    cd = M.chamfer_cm2(b, a, n=20000, seed=1)
    assert cd == pytest.approx(0.18, abs=0.02)   # + sampling noise of ~0.01 cm²
    f = M.fscore(b, a, thresholds_mm=(1, 5), n=20000, seed=1)
    assert f["1mm"] < 0.01 and f["5mm"] > 0.99
    same = M.chamfer_cm2(a, a, n=20000, seed=1)
    assert same < 0.01                                 # only sampling noise
    assert M.chamfer_cm2(b, a, seed=3) == M.chamfer_cm2(b, a, seed=3)   # seeded


def test_known_fscore_from_distances():
    d1 = np.array([0.0005, 0.002, 0.02, 0.0001])         # GT->pred: p1(1mm) = 0.5
    d2 = np.array([0.0005, 0.0005, 0.0005, 0.006])      # pred->GT: p2(1mm) = 0.75
    f = M.fscore_from_distances(d1, d2, (1.0, 5.0, 10.0))
    assert f["1mm"] == pytest.approx(2 * 0.5 * 0.75 / 1.25, abs=1e-6)
    assert f["5mm"] == pytest.approx(2 * 0.75 * 0.75 / 1.5, abs=1e-6)
    assert M.chamfer_from_distances(d1, d2) == pytest.approx(
        np.mean((d1 * 100) ** 2) + np.mean((d2 * 100) ** 2))


def test_chamfer_matches_brute_force_nn():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(300, 3)) * 0.05, rng.normal(size=(250, 3)) * 0.05
    D = np.linalg.norm(a[:, None] - b[None], axis=-1)
    d1, d2 = M.directional_distances(b, a)               # pred=b, gt=a (point clouds pass through)
    np.testing.assert_allclose(d1, D.min(1))
    np.testing.assert_allclose(d2, D.min(0))


@pytest.mark.parametrize("scale,shift", [(1.25, (0.012, -0.02, 0.007)), (0.8, (-0.03, 0.0, 0.01))])
def test_icp_recovers_scale_and_translation(scale, shift):
    gt = trimesh.creation.box((0.08, 0.04, 0.02))          # asymmetric, so the fit is determined
    src = sample_surface(gt.vertices, gt.faces, 4000, seed=0)
    dst = src.copy()
    src_moved = (src - np.array(shift)) / scale            # scale*src_moved + shift == dst
    al = M.icp_scale_translation(src_moved, dst, rms_stop=0.0, tol=1e-9)
    assert al.scale == pytest.approx(scale, rel=1e-3)
    np.testing.assert_allclose(al.translation, shift, atol=2e-4)


def test_gf_alignment_applies_hand_transform_to_object():
    gh, go = sphere(0.04), sphere(0.02, (0.07, 0, 0))
    s, t = 1.2, np.array([0.01, 0.02, -0.01])
    ph = (gh[0] * s + t, gh[1])
    po = (go[0] * s + t, go[1])
    r = M.evaluate_pair(ph, gh, po, go, align="gf", n=10000, seed=0)
    assert r["failures"] == []
    assert r["alignment"]["scale"] == pytest.approx(1 / s, rel=0.01)
    assert r["object"]["chamfer_cm2"] < 0.02 and r["object"]["fscore"]["5mm"] > 0.99
    r2 = M.evaluate_pair(ph, gh, po, go, align="hand-frame", n=10000, seed=0)
    assert r2["alignment"]["scale"] == 1.0 and r2["object"]["chamfer_cm2"] > 1.0


def test_empty_and_nan_meshes_are_failures_not_crashes():
    gh = sphere(0.04)
    nan = (np.full((4, 3), np.nan), np.array([[0, 1, 2], [0, 2, 3]]))
    empty = (np.zeros((0, 3)), np.zeros((0, 3), int))
    r = M.evaluate_pair(gh, gh, nan, gh, align="gf", n=2000)
    assert r["hand"] is not None and r["object"] is None
    assert r["failures"] == [{"part": "object", "reason": "pred object: vertices contain NaN or inf"}]
    r = M.evaluate_pair(empty, gh, gh, gh, align="gf", n=2000)
    assert r["hand"] is None and r["object"] is None and len(r["failures"]) == 2
    s = M.summarize([{**r, "id": "a"}, {**M.evaluate_pair(gh, gh, gh, gh, n=2000), "id": "b"}])
    assert s["parts"]["hand"]["evaluated"] == 1 and s["parts"]["hand"]["failed"] == 1
    assert {f["id"] for f in s["failures"]} == {"a"}


def test_interaction_metrics():
    hand = sphere(0.03)
    inter = sphere(0.03, (0.04, 0, 0))                   # overlapping by 2 cm
    apart = sphere(0.03, (0.2, 0, 0))
    pd = M.penetration_depth_mm(hand, inter)
    assert pd == pytest.approx(20.0, abs=1.0)
    # lens volume of two r=3 cm spheres at d=4 cm: pi (4r + d)(2r - d)^2 / 12
    lens = np.pi * (4 * 3 + 4) * (2 * 3 - 4) ** 2 / 12
    assert M.intersection_volume_cm3(hand, inter, pitch=0.001) == pytest.approx(lens, rel=0.1)
    assert M.in_contact(hand, inter) and not M.in_contact(hand, apart)
    assert M.penetration_depth_mm(hand, apart) == 0.0 and M.intersection_volume_cm3(hand, apart) == 0.0
