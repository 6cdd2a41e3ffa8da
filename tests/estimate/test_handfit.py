"""Hand fitting (hoi_core.estimate.handfit): kinematics equal HandModel.forward, the pose prior, and
fits that recover known hands from synthetic 8-camera keypoints and silhouettes (real numbers)."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from hoi_core.errors import InputError
from hoi_core.estimate import handfit as H
from hoi_core.estimate.handfit import (GraspPosePrior, HandFit, HandKinematics, fit_hand,
                                       keypoints_world)
from hoi_core.estimate.triangulate import triangulate
from hoi_core.geometry.camera import project_world
from hoi_core.geometry.transforms import look_at_cTw
from hoi_core.hand import HandModel, frames, limits
from hoi_core.hand.model import rodrigues

F_PX, SIZE = 300.0, 256


@pytest.fixture(autouse=True, scope="module")
def _one_thread():
    old = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(old)


def ring(target, n=8, radius=0.6):
    Ts = [look_at_cTw(np.array([radius * np.cos(a), radius * np.sin(a), 0.3 if i % 2 else 0.1]) + target, target)
          for i, a in enumerate(2 * np.pi * np.arange(n) / n)]
    K = np.array([[F_PX, 0, SIZE / 2], [0, F_PX, SIZE / 2], [0, 0, 1.0]])
    return np.stack([K] * n), np.stack(Ts)


def tt(a):
    return torch.tensor(np.asarray(a)[None], dtype=torch.float32)


def make_hand(seed, side="right", model=None):
    """A random hand inside the limits (scale 0.6), random root, small betas, and its 8 views."""
    rng = np.random.default_rng(seed)
    model = HandModel.builtin(side) if model is None else model
    gt = dict(hp=limits.sample_pose(rng, 1, side=side, scale=0.6)[0], go=rng.normal(0, 1.0, 3),
              be=rng.normal(0, 0.5, 10), tr=rng.normal(0, 0.03, 3) + [0.0, 0.0, 0.8])
    with torch.no_grad():
        out = model(global_orient=tt(gt["go"]), hand_pose=tt(gt["hp"]), betas=tt(gt["be"]), transl=tt(gt["tr"]))
    gt["J"] = out.joints[0].double().numpy()
    gt["V"] = out.vertices[0].double().numpy()
    Ks, Ts = ring(gt["J"].mean(0))
    uv = np.stack([project_world(K, T, gt["J"]) for K, T in zip(Ks, Ts)])
    views = [dict(K=Ks[i], cTw=Ts[i], uv=uv[i], conf=np.ones(21)) for i in range(8)]
    return model, gt, views


def silhouettes(V, faces, views, n=60000, seed=0):
    """Hand masks by splatting dense surface samples (closed, holes filled)."""
    from scipy import ndimage
    rng = np.random.default_rng(seed)
    f = faces[rng.integers(len(faces), size=n)]
    P = np.concatenate([(V[f] * rng.dirichlet([1, 1, 1], size=n)[..., None]).sum(1), V])
    out = []
    for v in views:
        uv = np.floor(project_world(v["K"], v["cTw"], P)).astype(int)
        ok = np.all((uv >= 0) & (uv < SIZE), axis=1)
        m = np.zeros((SIZE, SIZE), bool)
        m[uv[ok, 1], uv[ok, 0]] = True
        out.append(ndimage.binary_fill_holes(ndimage.binary_closing(m)))
    return out


def stacked(views):
    return (np.stack([v["uv"] for v in views]), np.stack([v["conf"] for v in views]),
            np.stack([v["K"] for v in views]), np.stack([v["cTw"] for v in views]))


@pytest.fixture(scope="module")
def prior():
    return GraspPosePrior.shipped()


def mano_like(side="right", seed=0):
    """The built-in arrays with MANO's traits: pose correctives (posedirs) and the wrist joint away
    from the origin (so the root rotates about a point != 0 and mTh != identity)."""
    from hoi_core.hand.numpy_hand import builtin_arrays
    a = dict(builtin_arrays(side))
    rng = np.random.default_rng(seed)
    shift = np.array([-0.09, 0.005, 0.006])
    a["template"] = np.asarray(a["template"]) + shift
    a["joints_template"] = np.asarray(a["joints_template"]) + shift
    a["posedirs"] = rng.normal(scale=1e-3, size=(len(a["template"]), 3, 135))
    return HandModel(a, name="mano_like")


# ------------------------------------------------------------------------------- kinematics
@pytest.mark.parametrize("side,kind", [("right", "builtin"), ("left", "builtin"), ("right", "mano_like")])
def test_keypoints_and_kinematics_equal_forward(side, kind):
    model = HandModel.builtin(side) if kind == "builtin" else mano_like(side)
    rng = np.random.default_rng(3)
    B = 3
    hp = torch.tensor(limits.sample_pose(rng, B, side=side), dtype=torch.float32)
    go = torch.tensor(rng.normal(0, 1.5, (B, 3)), dtype=torch.float32)
    be = torch.tensor(rng.normal(0, 1.0, (B, 10)), dtype=torch.float32)
    tr = torch.tensor(rng.normal(0, 0.3, (B, 3)), dtype=torch.float32)
    with torch.no_grad():
        out = model(global_orient=go, hand_pose=hp, betas=be, transl=tr)
        # model.keypoints (zero root) + the root rotation about the wrist joint and transl
        kw = keypoints_world(model, go, hp, be, tr)
        idx = np.arange(0, model.num_vertices, 11)
        kin = HandKinematics(model, idx)
        d = torch.float64
        kp, verts = kin(rodrigues(go.to(d)), hp.to(d), be.to(d), tr.to(d))
    assert torch.abs(kw - out.joints).max() < 1e-5
    assert torch.abs(kp - out.joints.double()).max() < 1e-5
    assert torch.abs(verts - out.vertices[:, idx].double()).max() < 1e-5
    # and the wrist frame of frames.wTh has its origin at the wrist keypoint
    wTh = frames.wTh(model, go, be, tr)
    assert torch.abs(wTh[:, :3, 3] - out.joints[:, 0]).max() < 1e-5


def test_distance_sampler_equals_grid_sample_and_its_gradient():
    model, gt, views = make_hand(0)
    views = [dict(v, sil=s) for v, s in zip(views, silhouettes(gt["V"], model.faces, views))]
    Ks, cTws, uv, conf, sils, occls = H._check_views(views)
    prob = H._Problem(model, "right", Ks, cTws, uv, conf, gt["J"], np.ones(21, bool), sils, occls, None,
                      dict(H.DEFAULTS))
    q = torch.tensor(np.random.default_rng(0).uniform(-10, SIZE + 10, (2, 8, 400, 2)))
    a = prob.sample_dist(q)
    b, g = prob.sample_dist(q, grad=True)
    ref = torch.nn.functional.grid_sample(prob.dist[:, None], (q / (SIZE / 2) - 1).transpose(0, 1),
                                          align_corners=False)[:, 0].transpose(0, 1)
    assert torch.abs(a - b).max() < 1e-9 and torch.abs(a - ref).max() < 1e-9
    assert float(a.max()) > 20                       # far from the hand: large distances
    eps = 1e-6
    gx = (prob.sample_dist(q + torch.tensor([eps, 0.0])) - prob.sample_dist(q - torch.tensor([eps, 0.0]))) / (2 * eps)
    assert torch.abs(gx - g[..., 0]).max() < 1e-4


def test_lm_gradient_equals_autograd_with_all_terms(prior):
    """J^T W r of the linearisation (chain rule through projections, distance sampling, coverage,
    limits, prior) equals the autograd gradient of the cost."""
    model, gt, views = make_hand(1)
    sil = silhouettes(gt["V"], model.faces, views)
    occl = [np.zeros_like(s) for s in sil]
    occl[0][:40] = True
    views = [dict(v, sil=s, occl=o) for v, s, o in zip(views, sil, occl)]
    Ks, cTws, uv, conf, sils, occls = H._check_views(views)
    prob = H._Problem(model, "right", Ks, cTws, uv, conf, gt["J"] + 0.004, np.ones(21, bool), sils, occls,
                      prior, dict(H.DEFAULTS))
    rng = np.random.default_rng(5)
    R0 = rodrigues(torch.tensor(gt["go"])[None])[0]
    hp = limits.sample_pose(rng, 1, scale=1.0)[0] * 1.3                      # some joints beyond the limits
    theta = torch.cat([torch.tensor([0.05, -0.03, 0.02]), torch.tensor(gt["tr"] + 0.01), torch.tensor(hp),
                       torch.tensor(gt["be"] * 0.5)]).double()
    prob.set_scales(theta, R0)
    free = torch.arange(61)
    r, J, g0, _assign = prob.linearise(theta, R0, free, torch.tensor(H._FD_STEP), True)
    assert set(g0) == {"joints3d", "joints2d", "silhouette", "coverage", "limits", "prior", "betas"}
    assert all(float(prob.terms(g0)[k][0]) > 0 for k in g0)
    sw = prob.irls(g0)
    grad_lm = J.T @ (sw * sw * r)
    th = theta.clone().requires_grad_(True)
    prob.cost(prob.groups(th[None], R0))[0].backward()
    rel = torch.abs(grad_lm - th.grad).max() / torch.abs(th.grad).max()
    assert rel < 1e-3, rel


# ------------------------------------------------------------------------------- prior
def test_prior_nll_save_load_and_mirror(tmp_path, prior):
    assert prior.n_poses >= 150 and "grasp-synthesis" in prior.source
    rng = np.random.default_rng(0)
    rand = limits.sample_pose(rng, 20)
    assert np.all(prior.nll(prior.mean) < prior.nll(rand))
    assert np.allclose(prior.precision @ prior.cov, np.eye(45), atol=1e-6)
    # torch and numpy agree; left = mirrored right
    t = prior.nll(torch.tensor(rand[:3]))
    assert np.allclose(t.numpy(), prior.nll(rand[:3]))
    assert np.allclose(prior.nll(limits.mirror_pose(rand), side="left"), prior.nll(rand))
    p = tmp_path / "prior.npz"
    prior.save(p)
    with np.load(p, allow_pickle=False) as z:
        assert int(z["n_poses"]) == prior.n_poses
    back = GraspPosePrior.load(p)
    assert np.allclose(back.cov, prior.cov) and back.source == prior.source
    # fit(): mean and covariance of a known Gaussian, shrinkage in [0, 1]
    A = rng.normal(0, 0.1, (45, 45))
    X = rng.normal(0, 1, (4000, 45)) @ A.T + 0.3
    fit = GraspPosePrior.fit(X, min_std=0.0)
    assert np.abs(fit.mean - 0.3).max() < 0.03
    assert 0.0 <= fit.shrinkage < 0.2
    assert np.abs(fit.cov - A @ A.T).max() < 0.1 * np.abs(A @ A.T).max()
    small = GraspPosePrior.fit(X[:30], min_std=0.05)
    assert small.shrinkage > fit.shrinkage and np.all(np.sqrt(np.diag(small.cov)) >= 0.05 - 1e-12)
    with pytest.raises(InputError, match="need at least 2 poses"):
        GraspPosePrior.fit(X[:1])
    with pytest.raises(InputError, match=r"\(N,45\)"):
        GraspPosePrior.fit(X[:, :40])


# ------------------------------------------------------------------------------- fitting
@pytest.mark.parametrize("seed,side", [(0, "right"), (1, "right"), (2, "left")])
def test_fit_recovers_known_hand_from_exact_keypoints(seed, side, prior):
    model, gt, views = make_hand(seed, side)
    tri = triangulate(*stacked(views))
    assert tri.valid.all()
    fit = fit_hand(model, views, tri.points, tri.valid, prior=prior)
    assert isinstance(fit, HandFit) and fit.init == "kabsch_palm" and fit.side == side
    mpjpe = np.linalg.norm(fit.joints_w - gt["J"], axis=1).mean() * 1000
    v_err = np.linalg.norm(fit.vertices_w - gt["V"], axis=1).mean() * 1000
    assert mpjpe < 1.0, mpjpe
    assert v_err < 2.0, v_err
    assert fit.mpjpe_to_triangulated_mm < 1.0 and fit.reproj_px_median < 0.5
    # the wrist frame: within 1 degree and 1 mm of the truth
    wTh_gt = frames.wTh(model.arrays, gt["go"][None], gt["be"][None], gt["tr"][None])[0]
    dR = fit.wTh[:3, :3].T @ wTh_gt[:3, :3]
    assert np.degrees(np.arccos(np.clip((np.trace(dR) - 1) / 2, -1, 1))) < 1.0
    assert np.linalg.norm(fit.wTh[:3, 3] - wTh_gt[:3, 3]) < 1e-3
    # the result is self-consistent: forward() of the returned parameters gives the returned joints
    assert limits.within(fit.hand_pose, side=side)
    with torch.no_grad():
        out = model(global_orient=tt(fit.global_orient), hand_pose=tt(fit.hand_pose), betas=tt(fit.betas),
                    transl=tt(fit.transl))
    assert np.abs(out.joints[0].numpy() - fit.joints_w).max() < 1e-5
    assert np.allclose(fit.wTh, frames.wTh(model.arrays, fit.global_orient[None], fit.betas[None],
                                           fit.transl[None])[0], atol=1e-6)
    assert fit.faces.shape == model.faces.shape and fit.vertices_w.shape == (model.num_vertices, 3)
    assert fit.losses["joints3d"] < fit.losses_init["joints3d"] * 0.01


def test_fit_mano_like_model(prior):
    model, gt, views = make_hand(6, model=mano_like())
    assert abs(float(model.rest_joints()[0, 0, 0])) > 0.05         # the wrist is not at the origin
    fit = fit_hand(model, views, prior=prior)
    assert np.linalg.norm(fit.joints_w - gt["J"], axis=1).mean() * 1000 < 1.0
    wTh_gt = frames.wTh(model.arrays, gt["go"][None], gt["be"][None], gt["tr"][None])[0]
    # mTh depends on betas here, which the joints determine only approximately: < 1 deg, < 1 mm
    assert np.abs(fit.wTh[:3, :3] - wTh_gt[:3, :3]).max() < 0.015
    assert np.linalg.norm(fit.wTh[:3, 3] - wTh_gt[:3, 3]) < 1e-3


def test_fit_without_prior_and_without_given_joints():
    model, gt, views = make_hand(3)
    fit = fit_hand(model, views)                                # triangulates itself
    assert fit.init == "kabsch_palm" and "prior" not in fit.losses
    assert np.linalg.norm(fit.joints_w - gt["J"], axis=1).mean() * 1000 < 0.5


def test_adam_optimiser_also_recovers_the_hand(prior):
    model, gt, views = make_hand(0)
    tri = triangulate(*stacked(views))
    fit = fit_hand(model, views, tri.points, tri.valid, prior=prior, optimizer="adam", steps=(20, 130))
    assert fit.optimizer == "adam" and fit.iterations == 150
    assert np.linalg.norm(fit.joints_w - gt["J"], axis=1).mean() * 1000 < 2.0


def test_joint_seen_in_one_view_still_counts(prior):
    model, gt, views = make_hand(4)
    tip = 8                                                    # index fingertip
    one = [dict(v, conf=v["conf"].copy()) for v in views]
    for v in one[1:]:
        v["conf"][[7, tip]] = 0.0                              # index3 and the tip: view 0 only
    one[0]["conf"][7] = 0.0
    none = [dict(v, conf=v["conf"].copy()) for v in one]
    none[0]["conf"][tip] = 0.0
    tri = triangulate(*stacked(one))
    assert not tri.valid[tip] and not tri.valid[7] and tri.valid.sum() == 19
    f1 = fit_hand(model, one, tri.points, tri.valid, prior=prior)
    f0 = fit_hand(model, none, tri.points, tri.valid, prior=prior)
    e1 = np.linalg.norm(f1.joints_w[tip] - gt["J"][tip]) * 1000
    e0 = np.linalg.norm(f0.joints_w[tip] - gt["J"][tip]) * 1000
    reproj1 = np.linalg.norm(project_world(views[0]["K"], views[0]["cTw"], f1.joints_w[tip]) - views[0]["uv"][tip])
    reproj0 = np.linalg.norm(project_world(views[0]["K"], views[0]["cTw"], f0.joints_w[tip]) - views[0]["uv"][tip])
    assert reproj1 < 0.5 and reproj0 > 3.0, (reproj1, reproj0)
    assert e1 < 0.5 * e0, (e1, e0)


def test_silhouette_term_pulls_unseen_finger_and_occluders_are_allowed(prior):
    model, gt, views = make_hand(0)
    hidden = [6, 7, 8]                                         # index2, index3, tip: no keypoints
    sils = silhouettes(gt["V"], model.faces, views)
    vs = [dict(v, conf=v["conf"].copy(), sil=s) for v, s in zip(views, sils)]
    for v in vs:
        v["conf"][hidden] = 0.0
    tri = triangulate(*stacked(vs))
    off = fit_hand(model, vs, tri.points, tri.valid, prior=prior, w_sil=0.0, w_cover=0.0)
    on = fit_hand(model, vs, tri.points, tri.valid, prior=prior)
    assert on.losses["silhouette"] < 0.5 * off.losses["silhouette"]
    assert on.losses["coverage"] < 0.5 * off.losses["coverage"]
    assert on.losses["silhouette"] < on.losses_init["silhouette"]
    err_off = np.linalg.norm(off.joints_w[hidden] - gt["J"][hidden], axis=1).max() * 1000
    err_on = np.linalg.norm(on.joints_w[hidden] - gt["J"][hidden], axis=1).max() * 1000
    assert err_on < 15.0 and err_on < 0.5 * err_off, (err_on, err_off)
    # an occluder hides the fingers in every view: without ``occl`` the fit is pushed off the
    # hidden part of the hand; with it, the hidden pixels are allowed and the fit stays put
    cut, occ = [], []
    for v in views:
        uvf = project_world(v["K"], v["cTw"], gt["J"][[6, 7, 8, 10, 11, 12]])
        box = np.zeros((SIZE, SIZE), bool)
        lo, hi = np.floor(uvf.min(0)).astype(int) - 6, np.ceil(uvf.max(0)).astype(int) + 6
        box[max(lo[1], 0):hi[1], max(lo[0], 0):hi[0]] = True
        occ.append(box)
    for v, s, o in zip(vs, sils, occ):
        cut.append(dict(v, sil=s & ~o, occl=o))
    with_occl = fit_hand(model, cut, tri.points, tri.valid, prior=prior)
    no_occl = fit_hand(model, [dict(v, occl=None) for v in cut], tri.points, tri.valid, prior=prior)
    e_with = np.linalg.norm(with_occl.joints_w - gt["J"], axis=1).mean() * 1000
    e_without = np.linalg.norm(no_occl.joints_w - gt["J"], axis=1).mean() * 1000
    assert e_with < e_without, (e_with, e_without)
    assert with_occl.losses["silhouette"] < 1e-6


def test_coarse_initialisations_are_reported(prior):
    model, gt, views = make_hand(5)
    tri = triangulate(*stacked(views))
    few = tri.valid.copy()
    few[[0, 1, 5, 9]] = False                              # 2 palm joints left, 15 others
    f = fit_hand(model, views, tri.points, few, prior=prior)
    assert f.init == "kabsch_joints"
    assert np.linalg.norm(f.joints_w - gt["J"], axis=1).mean() * 1000 < 2.0
    one = np.zeros(21, bool)
    one[0] = True
    f = fit_hand(model, views, tri.points, one, prior=prior, steps=(4, 6))
    assert f.init == "centroid" and np.all(np.isfinite(f.joints_w))
    three = dict(views[0], conf=np.where(np.arange(21) < 3, 1.0, 0.0))  # one view, 3 keypoints
    f = fit_hand(model, [three], prior=prior, steps=(4, 6))
    assert f.init == "camera_ray" and np.all(np.isfinite(f.joints_w))
    assert np.isnan(f.mpjpe_to_triangulated_mm)


@pytest.mark.parametrize("seed,view", [(1, 0), (3, 3)])
def test_single_view_fit_finds_pose_and_depth(seed, view, prior):
    """One view, nothing triangulated: the rotation search + linear translation puts the hand at the
    right depth (up to the size the unknown betas allow) and the fit explains the keypoints."""
    model, gt, views = make_hand(seed)
    f = fit_hand(model, [views[view]], prior=prior)
    assert f.init == "single_view_pnp"
    root_rel = np.linalg.norm((f.joints_w - f.joints_w[0]) - (gt["J"] - gt["J"][0]), axis=1).mean() * 1000
    absolute = np.linalg.norm(f.joints_w - gt["J"], axis=1).mean() * 1000
    assert f.reproj_px_median < 1.0 and root_rel < 12.0 and absolute < 40.0, (root_rel, absolute)


def test_input_errors():
    model, gt, views = make_hand(0)
    with pytest.raises(InputError, match="non-empty list"):
        fit_hand(model, [])
    with pytest.raises(InputError, match=r"views\[1\]\['K'\]"):
        fit_hand(model, [views[0], dict(views[1], K=np.eye(2))])
    with pytest.raises(InputError, match=r"views\[0\]\['cTw'\] must be a finite"):
        fit_hand(model, [dict(views[0], cTw=np.full((4, 4), np.nan))] + views[1:])
    with pytest.raises(InputError, match=r"views\[0\]\['uv'\] must have shape \(21,2\)"):
        fit_hand(model, [dict(views[0], uv=np.zeros((20, 2)))] + views[1:])
    with pytest.raises(InputError, match="has no 'conf'"):
        fit_hand(model, [{k: v for k, v in views[0].items() if k != "conf"}])
    with pytest.raises(InputError, match="left hand"):
        fit_hand(HandModel.builtin("left"), views, side="right")
    with pytest.raises(InputError, match="unknown fit_hand option"):
        fit_hand(model, views, w_typo=1.0)
    with pytest.raises(InputError, match="joints_w must have shape"):
        fit_hand(model, views, joints_w=np.zeros((20, 3)))
    with pytest.raises(InputError, match="nothing to fit"):
        fit_hand(model, [dict(v, conf=np.zeros(21)) for v in views])
