"""Grasp synthesis and quality: real hand model, real SDF, real pybullet (fast settings)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch
import trimesh

from hoi_core.cli.main import main
from hoi_core.errors import InputError
from hoi_core.grasp import quality as Q
from hoi_core.grasp.sdf_grid import ObjectSDF, exact_sdf
from hoi_core.grasp.objective import GraspObjective, OptimiseResult, optimise
from hoi_core.grasp.synthesize import HandProxy, hand_zones, reduced_model, synthesize_grasps
from hoi_core.hand import HandModel
from hoi_core.hand.poses import PRESETS
from hoi_core.objects import sample_object


@pytest.fixture(scope="module")
def hand():
    return HandModel.builtin("right")


def test_sdf_grid_matches_exact_near_surface():
    obj = sample_object("can", 0)
    sdf = ObjectSDF(obj.vertices, obj.faces)
    rng = np.random.default_rng(0)
    p = rng.uniform(obj.vertices.min(0) - 0.05, obj.vertices.max(0) + 0.05, (4000, 3))
    ex = exact_sdf(p, obj.vertices, obj.faces)
    gr = sdf(torch.tensor(p)).numpy()
    near = np.abs(ex) < 0.006
    assert np.abs(ex - gr)[near].max() < 0.75 * sdf.pitch + 1e-4
    assert np.all(np.sign(gr[np.abs(ex) > 0.004]) == np.sign(ex[np.abs(ex) > 0.004]))
    # one query point gives the same as in a batch (point-cloud-utils alone gets it wrong)
    k = int(np.argmin(ex))
    assert exact_sdf(p[k], obj.vertices, obj.faces) == pytest.approx([ex[k]], abs=1e-9)
    # outside the grid the value keeps growing with the distance (attraction from far away)
    far = torch.tensor([[0.5, 0.0, 0.05], [1.0, 0.0, 0.05]])
    v = sdf(far).numpy()
    assert v[1] - v[0] == pytest.approx(0.5, abs=1e-3)
    # gradient flows to the points and the normal points outward on the side wall
    q = torch.tensor([[obj.params["radius"] + 0.003, 0.0, obj.extents[2] / 2]], requires_grad=True)
    sdf(q).sum().backward()
    assert q.grad[0, 0] > 0.9
    n = sdf.normals(q.detach())
    assert n[0, 0] > 0.95


def test_zones_reduced_model_and_proxy(hand):
    z = hand_zones(hand)
    assert {"thumb_tip", "index_tip", "middle_tip", "ring_tip", "pinky_tip", "palm"} <= set(z.zones)
    assert all(len(v) > 3 for v in z.zones.values())
    assert z.palm_centre[2] < 0  # the palm faces -z
    sub, zs = reduced_model(hand, z)
    pose = torch.tensor(PRESETS["power"][None], dtype=torch.float32)
    go = torch.tensor([[0.3, -0.2, 0.1]])
    a = hand(global_orient=go, hand_pose=pose).vertices[0]
    b = sub(global_orient=go, hand_pose=pose).vertices[0]
    for k in z.zones:
        assert torch.allclose(a[z.zones[k]], b[zs.zones[k]], atol=1e-6)
    # the proxy agrees in sign with the real hand surface for points well inside / outside
    out = hand(global_orient=go, hand_pose=pose)
    hv = out.vertices[0].numpy().astype(np.float64)
    p = np.random.default_rng(1).uniform(hv.min(0), hv.max(0), (3000, 3))
    ex = exact_sdf(p, hv, hand.faces_closed)
    px = HandProxy(hand)(out.transforms, torch.tensor(p, dtype=torch.float32))[0].numpy()
    deep = px < -0.003
    assert deep.sum() > 50 and (ex[deep] < 0.002).mean() > 0.98  # proxy-inside is truly (nearly) inside


def test_quality_figures_on_known_configuration(hand):
    # a box pressed into the palm: the depth equals the analytic box SDF at the hand vertices
    v = hand().vertices[0].numpy().astype(np.float64)
    f = hand.faces_closed
    z = hand_zones(hand)
    palm = v[z.zones["palm"]]
    centre = np.array([palm[:, 0].mean(), palm[:, 1].mean(), np.median(palm[:, 2]) + 0.004 - 0.02])
    half = np.array([0.015, 0.015, 0.02])
    box = trimesh.creation.box(2 * half)
    box.apply_translation(centre)
    d = np.abs(v - centre) - half
    box_sdf = np.linalg.norm(np.maximum(d, 0), axis=1) + np.minimum(d.max(1), 0)
    q = Q.static_quality(v, f, z.labels, box.vertices, box.faces)
    assert q["max_penetration_mm"] == pytest.approx(max(-box_sdf.min(), 0) * 1000, abs=1e-3)
    assert q["max_penetration_mm"] > 2.0
    assert "palm" in q["contact_regions"] and q["min_distance_mm"] == 0.0
    assert q["intersection_volume_cm3"] > 0.5
    assert not Q.passes(q)
    # moved 2 cm away: no contact, distance 2 cm
    box.apply_translation((0, 0, -0.025))
    q2 = Q.static_quality(v, f, z.labels, box.vertices, box.faces)
    assert q2["max_penetration_mm"] == 0.0 and q2["n_contact_regions"] == 0
    assert q2["intersection_volume_cm3"] == 0.0
    assert 15.0 < q2["min_distance_mm"] < 25.0
    # simulation: a box resting on an upturned flat palm stays; without support it falls
    flip = np.diag([1.0, -1.0, -1.0])  # rotate the hand 180 deg about x: palm up
    hv_up = v @ flip.T
    palm_up = hv_up[z.zones["palm"]]
    b2 = trimesh.creation.box((0.03, 0.03, 0.03))
    b2.apply_translation((palm_up[:, 0].mean(), palm_up[:, 1].mean(), palm_up[:, 2].max() + 0.0155))
    so = Q.SimObject(b2.vertices, b2.faces)
    assert so.method == "convex_hull"
    assert Q.simulation_displacement(so, hv_up, f[:, ::-1], seconds=0.5) < 0.01
    b2.apply_translation((0.3, 0, 0))
    so2 = Q.SimObject(b2.vertices, b2.faces)
    assert Q.simulation_displacement(so2, hv_up, f[:, ::-1], seconds=0.5) > 0.9  # free fall: 1.2 m


def test_sim_hand_pieces_hug_the_hand_and_hold_only_real_grasps(hand):
    from hoi_core.grasp.synthesize import _sim_pieces

    z = hand_zones(hand)
    f = hand.faces_closed
    pieces = _sim_pieces(hand, z)
    assert len(np.unique(pieces)) > len(np.unique(z.labels))  # the palm and thenar are split
    v = hand(hand_pose=torch.tensor(PRESETS["power"][None], dtype=torch.float32)).vertices[0].numpy().astype(np.float64)
    hulls = Q.hand_pieces(v, pieces)
    assert sum(len(h) for h in hulls) >= 0.99 * len(v)
    # hull surfaces stay close to the real surface around the palm centre (where objects rest):
    # at most ~4 mm out (the webs between the finger bases, the thenar fold), mostly < 1.5 mm
    palm_c = v[z.zones["palm"]].mean(0)
    far = []
    for h in hulls:
        hm = trimesh.convex.convex_hull(h)
        q, _ = trimesh.sample.sample_surface(hm, 300, seed=0)
        q = q[np.linalg.norm(q - palm_c, axis=1) < 0.03]
        if len(q):
            far.append(exact_sdf(q, v, f).max())
    assert far and max(far) < 0.004 and np.median(far) < 0.0015
    # the palm turned to face -x, a box pressed 1 mm into it from one side only: nothing holds it
    R = trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0])[:3, :3]
    v0 = hand().vertices[0].numpy().astype(np.float64)
    hv = v0 @ R.T
    palm = hv[z.zones["palm"]]
    box = trimesh.creation.box((0.03, 0.03, 0.03))
    box.apply_translation((palm[:, 0].min() - 0.015 + 0.001, palm[:, 1].mean(), palm[:, 2].mean()))
    so = Q.SimObject(box.vertices, box.faces)
    assert Q.simulation_displacement(so, hv, f, pieces=pieces) > 1.0  # free fall, extrapolated
    assert Q.simulation_displacement(so, hv, f, pieces=pieces, early_exit=False) > 1.0
    # palm up under the box: it rests there
    flip = np.diag([1.0, -1.0, -1.0])
    hv_up = v0 @ flip.T
    pu = hv_up[z.zones["palm"]]
    b2 = trimesh.creation.box((0.03, 0.03, 0.03))
    b2.apply_translation((pu[:, 0].mean(), pu[:, 1].mean(), pu[:, 2].max() + 0.0155))
    assert Q.simulation_displacement(Q.SimObject(b2.vertices, b2.faces), hv_up, f[:, ::-1], pieces=pieces) < 0.01


def test_intersection_volume_with_grid_equals_exact(hand):
    obj = sample_object("box", 2)
    sdf = ObjectSDF(obj.vertices, obj.faces)
    z = hand_zones(hand)
    v = hand(hand_pose=torch.tensor(PRESETS["power"][None], dtype=torch.float32)).vertices[0].numpy().astype(np.float64)
    # push the palm 4 mm into the box top
    v = v - v[z.zones["palm"]].mean(0) + np.array([0.0, 0.0, obj.vertices[:, 2].max() + 0.0125 - 0.004])
    a = Q.intersection_volume(v, hand.faces_closed, obj.vertices, obj.faces)
    b = Q.intersection_volume(v, hand.faces_closed, obj.vertices, obj.faces, sdf=sdf)
    assert a > 1e-7 and a == pytest.approx(b, rel=1e-9)


def test_vhacd_for_concave_object():
    mug = sample_object("mug", 0)
    so = Q.SimObject(mug.vertices, mug.faces)
    assert so.method == "vhacd" and len(so.pieces) > 2


@pytest.mark.parametrize("category,holds", [("can", True), ("cellphone", False), ("ball", True)])
def test_synthesis_fast_meets_goals(hand, category, holds):
    obj = sample_object(category, 3)
    grasps = synthesize_grasps(obj, n=2, rng=0, hand_model=hand, fast=True)
    assert len(grasps) == 2 and [g.rank for g in grasps] == [0, 1]
    g = grasps[0]
    q = g.quality
    for key in ("max_penetration_mm", "intersection_volume_cm3", "n_contact_regions", "min_distance_mm",
                "sim_displacement_cm"):
        assert key in q and np.isfinite(q[key])
    # wall times are kept apart from the figures, in Grasp.timings
    assert not any(k.startswith(("seconds", "time")) for k in q)
    assert set(g.timings) == {"seconds_per_grasp", "sdf", "optimise", "evaluate_and_simulate"}
    assert all(np.isfinite(v) and v >= 0 for v in g.timings.values())
    assert q["search"]["objective"] == GraspObjective().to_dict()
    # every returned grasp is simulated, so passes_goals always includes the simulation
    assert all("sim_displacement_cm" in x.quality for x in grasps)
    assert all(x.quality["passes_goals"] == Q.passes(x.quality) for x in grasps)
    assert q["search"]["rounds"] >= 1 and q["search"]["simulated"] >= 2
    # the best grasp meets the static goals (fast settings); the figures are re-measured here
    assert q["max_penetration_mm"] <= 2.0 and q["n_contact_regions"] >= 3 and q["min_distance_mm"] <= 5.0
    # ... and holds the object in simulation (the ball fell out of every grasp of the first
    # version). With the fast settings (60 steps) the phone of seed 3 still slides 4 cm: only the
    # default settings hold it (bench/grasp.py), so it is checked for the static goals only.
    if holds:
        assert q["passes_goals"] and q["sim_displacement_cm"] <= 2.0
    s = exact_sdf(g.vertices, obj.vertices, obj.faces)
    assert max(-s.min(), 0) * 1000 == pytest.approx(q["max_penetration_mm"], abs=0.05)
    # hand parameters reproduce the vertices (object frame) and oTh maps the wrist
    out = hand(global_orient=torch.tensor(g.global_orient[None], dtype=torch.float32),
               hand_pose=torch.tensor(g.hand_pose[None], dtype=torch.float32),
               betas=torch.tensor(g.betas[None], dtype=torch.float32),
               transl=torch.tensor(g.transl[None], dtype=torch.float32))
    assert np.allclose(out.vertices[0].numpy(), g.vertices, atol=1e-5)
    assert np.allclose(g.oTh[:3, 3], out.joints[0, 0].numpy(), atol=1e-5)
    from hoi_core.hand import limits
    assert limits.within(g.hand_pose)
    json.dumps(g.params())
    json.dumps(g.quality)


def test_determinism_and_errors(hand):
    obj = sample_object("box", 1)
    a = synthesize_grasps(obj, n=1, rng=5, hand_model=hand, fast=True, simulate=False, n_candidates=4, iters=10)
    b = synthesize_grasps(obj, n=1, rng=5, hand_model=hand, fast=True, simulate=False, n_candidates=4, iters=10)
    assert np.allclose(a[0].vertices, b[0].vertices, atol=1e-6)
    assert a[0].quality == b[0].quality  # no wall times among the figures: reruns compare equal
    assert "sim_displacement_cm" not in a[0].quality
    with pytest.raises(InputError):
        synthesize_grasps((np.zeros((0, 3)), np.zeros((0, 3), int)), n=1)
    with pytest.raises(InputError):
        synthesize_grasps(obj, n=0)


def test_cli_grasp(tmp_path, capsys):
    src = tmp_path / "can.ply"
    sample_object("can", 2).to_trimesh().export(src)
    out = tmp_path / "g"
    assert main(["grasp", "--object", str(src), "--n", "2", "--seed", "1", "--out", str(out), "--fast", "--json"]) == 0
    summary = json.loads((out / "grasps.json").read_text())
    assert len(summary["grasps"]) == 2 and summary["frame"] == "o"
    # --json (issue 17): one object on stdout, the written folder's summary with each grasp's quality
    printed = capsys.readouterr().out.splitlines()
    assert len(printed) == 1
    doc = json.loads(printed[0])
    assert doc["out"] == str(out) and doc["summary"] == str(out / "grasps.json") and doc["n"] == 2
    assert doc["object"] == {"category": summary["object"]["category"], "id": summary["object"]["id"]}
    assert [(g["rank"], g["folder"], g["quality"]) for g in doc["grasps"]] == \
        [(g["rank"], g["folder"], g["quality"]) for g in summary["grasps"]]
    assert doc["passing"] == sum(g["quality"]["passes_goals"] for g in summary["grasps"])
    for g in summary["grasps"]:
        d = out / g["folder"]
        params = json.loads((d / "params.json").read_text())
        assert len(params["hand_pose"]) == 45 and len(params["betas"]) == 10
        quality = json.loads((d / "quality.json").read_text())
        assert "max_penetration_mm" in quality and "seconds_per_grasp" not in quality
        assert g["timings"]["seconds_per_grasp"] > 0 and g["quality"] == quality
        with np.load(d / "hand.npz") as z:
            assert z["vertices"].dtype == np.float32 and z["faces"].dtype == np.int32
        assert (d / "hand.ply").exists()
    assert (out / "object.ply").exists() and (out / "object.npz").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["can.ply", "g"]  # no temporary folder left
    # bad inputs: clear error, nothing written
    bad = tmp_path / "bad.obj"
    bad.write_text("v 0 0 0\n")
    assert main(["grasp", "--object", str(bad), "--out", str(tmp_path / "g2")]) == 2
    assert "bad.obj" in capsys.readouterr().err
    assert main(["grasp", "--object", str(src), "--units", "mm", "--out", str(tmp_path / "g3")]) == 2
    assert "wrong --units" in capsys.readouterr().err
    assert not (tmp_path / "g2").exists() and not (tmp_path / "g3").exists()


def test_back_off_moves_a_slightly_penetrating_grasp_out_and_keeps_good_ones(hand):
    """A grasp that passes the static goals, pushed 1 mm further into the object (now over the
    2 mm penetration goal), is moved back out along the object's normal until it passes again; a
    grasp that already passes is left where it is."""
    from hoi_core.grasp.synthesize import _back_off

    obj = sample_object("can", 3)
    g = synthesize_grasps(obj, n=1, rng=0, hand_model=hand, fast=True, simulate=False)[0]
    z = hand_zones(hand)
    sdf = ObjectSDF(obj.vertices, obj.faces)
    q = Q.static_quality(g.vertices, hand.faces_closed, z.labels, obj.vertices, obj.faces, volume=False)
    assert Q.passes(q, with_sim=False)
    shift, q_same = _back_off(g.vertices, hand.faces_closed, z.labels, obj.vertices, obj.faces, sdf, q)
    assert np.all(shift == 0) and q_same is q
    s = exact_sdf(g.vertices, obj.vertices, obj.faces)
    k = int(np.argmin(s))
    inward = -sdf.normals(torch.tensor(g.vertices[k], dtype=torch.float32)).numpy()
    depth_mm = max(-s[k], 0.0) * 1000
    pushed = g.vertices + inward * (2.0 - depth_mm + 0.8) * 1e-3          # 2.8 mm at the deepest point
    qp = Q.static_quality(pushed, hand.faces_closed, z.labels, obj.vertices, obj.faces, volume=False)
    assert 2.0 < qp["max_penetration_mm"] <= 4.0 and not Q.passes(qp, with_sim=False)
    shift, qb = _back_off(pushed, hand.faces_closed, z.labels, obj.vertices, obj.faces, sdf, qp)
    assert np.linalg.norm(shift) > 0.5e-3 and Q.passes(qb, with_sim=False)
    assert qb["max_penetration_mm"] <= 2.0


def test_optimise_uses_the_named_objective(hand):
    """optimise returns an OptimiseResult; the default GraspObjective reproduces itself, and its
    named weights are the ones used (no contact pull: the hand does not move toward the object)."""
    import dataclasses

    from hoi_core.grasp.init import initial_candidates, preclose

    obj = sample_object("can", 1)
    sdf = ObjectSDF(obj.vertices, obj.faces)
    z = hand_zones(hand)
    sub, zs = reduced_model(hand, z)
    go, tr, hp, _nm, nrm, fam = initial_candidates(obj.vertices, obj.faces, z, hand, 3, np.random.default_rng(0),
                                                   "right")
    be = np.zeros((3, 10))
    tr, hp = preclose(sdf, sub, zs, go, tr, hp, be, nrm)
    kw = dict(iters=6, side="right", support=[1.0 if f == "support" else 0.0 for f in fam])
    a = optimise(sdf, sub, zs, go, tr, hp, be, **kw)
    b = optimise(sdf, sub, zs, go, tr, hp, be, objective=GraspObjective(), **kw)
    assert isinstance(a, OptimiseResult) and a.iters == 6
    assert a.global_orient.shape == (3, 3) and a.transl.shape == (3, 3) and a.hand_pose.shape == (3, 45)
    for f in ("global_orient", "transl", "hand_pose"):
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    c = optimise(sdf, sub, zs, go, tr, hp, be, objective=dataclasses.replace(GraspObjective(), contact_weight=0.0),
                 **kw)
    assert not np.allclose(c.transl, a.transl, atol=1e-7)
    with pytest.raises(dataclasses.FrozenInstanceError):
        GraspObjective().contact_weight = 1.0  # type: ignore[misc]


def test_synthesize_takes_keywords_and_passes_accepts_goals():
    """_synthesize's parameters are keyword-only; quality.passes checks other thresholds (the
    scene composer's relaxed gate) through goals=."""
    import inspect

    from hoi_core.grasp import synthesize as SY
    from hoi_core.scene.grasps import RELAXED_GRASP_GATE, grasp_acceptable

    ps = list(inspect.signature(SY._synthesize).parameters.values())
    assert ps[0].kind is inspect.Parameter.POSITIONAL_OR_KEYWORD
    assert all(p.kind is inspect.Parameter.KEYWORD_ONLY for p in ps[1:])
    q = {"max_penetration_mm": 4.0, "n_contact_regions": 2, "min_distance_mm": 3.0}
    assert not Q.passes(q, with_sim=False)
    assert Q.passes(q, with_sim=False, goals=RELAXED_GRASP_GATE)
    assert grasp_acceptable(q, False) and not grasp_acceptable(q, True)
    assert not grasp_acceptable({**q, "n_contact_regions": 1}, False)
    assert not grasp_acceptable({"n_contact_regions": 5}, False)  # missing figures: not usable


def test_object_points_exact_seeded_and_even(caplog):
    """The proxy term's object points come from the project's seeded sampler thinned by farthest
    points: exactly n of them (trimesh's rejection sampler gave 1451/1500 on this mug and logged
    "only got N/1500 samples!"), the same for a seed, spread more evenly than raw samples."""
    import logging

    from hoi_core.geometry.sampling import sample_surface
    from hoi_core.grasp.proxy import object_points

    mug = sample_object("mug", 4)
    with caplog.at_level(logging.WARNING):
        p = object_points(mug.vertices, mug.faces, 1500, seed=1)
    assert p.shape == (1500, 3) and not caplog.records
    np.testing.assert_array_equal(p, object_points(mug.vertices, mug.faces, 1500, seed=1))
    assert not np.array_equal(p, object_points(mug.vertices, mug.faces, 1500, seed=2))
    assert np.abs(exact_sdf(p[:200], mug.vertices, mug.faces)).max() < 1e-6  # on the surface
    from scipy.spatial import cKDTree

    raw = sample_surface(mug.vertices, mug.faces, 1500, seed=1)
    nn = lambda x: cKDTree(x).query(x, k=2)[0][:, 1]  # noqa: E731
    assert nn(p).min() > 3 * nn(raw).min() and nn(p).std() < nn(raw).std()
