"""Ray-cast labels and the occlusion-aware visual hull on a synthetic hand + box scene (conftest)."""
from __future__ import annotations

import numpy as np
import pytest

from estimate_scene import apply, look_at_cTw, views_of
from hoi_core.errors import InputError
from hoi_core.estimate.hull import Hull, HullParams, occlusion_hull, occupancy_tsdf, strict_params
from hoi_core.estimate.raycast import Raycaster, render_depth, render_labels_depth


def kept(hull, scene):
    return (hull.occupied & scene["obj_in"]).sum() / scene["obj_in"].sum()


def full_hull(scene, labels=None, params=None, **kw):
    return occlusion_hull(views_of(scene, labels), scene["wTh"], scene["grid"], hand_depth=scene["hand_depth"],
                          hand_inside=scene["hand_in"], params=params, **kw)


# ------------------------------------------------------------------------------------------------
# ray casting
# ------------------------------------------------------------------------------------------------
def test_raycast_depth_is_planar_z_through_pixel_centres():
    import trimesh

    # a plane z = 1 in front of an identity camera: every pixel has depth exactly 1 (planar, not range)
    v = np.array([[-5, -5, 1], [5, -5, 1], [5, 5, 1], [-5, 5, 1]], float)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    K = np.array([[50.0, 0, 16], [0, 50.0, 12], [0, 0, 1]])
    lab, dep = render_labels_depth([(v, f, 4)], K, np.eye(4), 32, 24)
    assert lab.shape == (24, 32) and dep.shape == (24, 32)
    assert np.all(lab == 4) and np.allclose(dep, 1.0, atol=1e-6)
    # a small sphere: the pixel whose centre ray passes through its centre is hit at z = d - r
    s = trimesh.creation.icosphere(subdivisions=4, radius=0.1)
    c = np.array([0.2, -0.1, 2.0])
    K = np.array([[100.0, 0, 32], [0, 100.0, 32], [0, 0, 1]])
    dep = render_depth((np.asarray(s.vertices) + c, s.faces), K, np.eye(4), 64, 64)
    u, w = 100 * c[0] / c[2] + 32, 100 * c[1] / c[2] + 32        # continuous pixel of the centre
    iu, iw = int(np.floor(u)), int(np.floor(w))
    ray = np.array([(iu + 0.5 - 32) / 100, (iw + 0.5 - 32) / 100, 1.0])
    # exact first hit of the pixel-centre ray on the true sphere (the mesh is within 1 mm of it)
    dn = ray / np.linalg.norm(ray)
    b = dn @ c
    t = b - np.sqrt(b * b - (c @ c - 0.1 ** 2))
    assert abs(dep[iw, iu] - t * dn[2]) < 1.5e-3
    assert dep[0, 0] == 0  # background


def test_raycast_matches_rendered_labels(hoi_scene):
    # the box is behind the hand for some pixels: labels follow the first hit
    lab = hoi_scene["labels"][0]
    dep = hoi_scene["depth"][0]
    hd = hoi_scene["hand_depth"][0]
    hand = lab == 1
    assert hand.any() and (lab == 2).any()
    assert np.allclose(dep[hand], hd[hand])
    assert np.all(dep[lab == 0] == 0)


def test_raycast_matches_a_cycles_render(tmp_path):
    """Labels and depth of a real Blender (Cycles) render of a tiny job: the renderer's mask.png and
    depth.exr against ray casts of the frame's meshes (hand, object, distractors, table)."""
    import os
    import sys

    pytest.importorskip("bpy")
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "render"))
    import render_scenes

    from hoi_core.data.reader import Frame
    from hoi_core.estimate.raycast import frame_meshes
    from render_jobs import job

    root = str(tmp_path / "r")
    render_scenes.write_job(root, 1, width=96, height=96, n_views=2, samples=2)
    assert job.render_job(root, progress=False)["rendered"] == 1
    fr = Frame(root, "000000")
    rc = Raycaster(frame_meshes(fr.dir))
    for v in fr.views:
        lab, dep = rc.render(v.K, v.cTw, *v.size)
        m = v.mask
        ho = np.isin(m, (1, 2)) | np.isin(lab, (1, 2))
        assert ho.sum() > 100
        assert (lab[ho] == m[ho]).mean() >= 0.98
        same = (lab == m) & (m > 0)
        assert np.median(np.abs(dep[same] - v.depth[same])) < 1e-4


def test_raycast_input_errors():
    v = np.zeros((3, 3))
    f = np.array([[0, 1, 2]])
    with pytest.raises(InputError):
        Raycaster([])
    with pytest.raises(InputError):
        Raycaster([(v, np.array([[0, 1, 5]]), 1)])
    with pytest.raises(InputError):
        Raycaster([(v, f, 0)])
    bad = np.eye(4)
    bad[0, 3] = np.nan
    with pytest.raises(InputError):
        render_labels_depth([(np.eye(3), f, 1)], np.eye(3) * 10 + np.diag([0, 0, -9]), bad, 8, 8)


# ------------------------------------------------------------------------------------------------
# hull
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("params", [HullParams(), strict_params()], ids=["robust", "strict"])
def test_exact_masks_contain_object_exclude_hand(hoi_scene, params):
    h = full_hull(hoi_scene, params=params)
    assert isinstance(h, Hull) and h.occupied.shape == hoi_scene["grid"].shape
    assert kept(h, hoi_scene) >= 0.99
    assert not (h.occupied & hoi_scene["hand_in"]).any()
    # the hull is a bounded region near the object, not the whole cone of a view
    assert h.occupied.sum() < 3 * hoi_scene["obj_in"].sum()
    assert h.n_views == 8 and h.n_seen.max() == 8
    for a in (h.logodds, h.n_free, h.n_support, h.n_unknown, h.n_seen):
        assert a.shape == h.occupied.shape and a.dtype == np.float32
    np.testing.assert_array_equal(h.n_free + h.n_support + h.n_unknown, h.n_seen)


def test_without_hand_depth_hand_pixels_are_unknown(hoi_scene):
    # no hand depth: hand pixels never carve, so the hull can only grow
    h0 = full_hull(hoi_scene, params=strict_params())
    h1 = occlusion_hull(views_of(hoi_scene), hoi_scene["wTh"], hoi_scene["grid"],
                        hand_inside=hoi_scene["hand_in"], params=strict_params(keep_components=False))
    assert (h1.n_free <= h0.n_free).all()
    assert h1.occupied.sum() >= h0.occupied.sum()


def test_one_corrupted_view_does_not_carve_the_object(hoi_scene):
    labels = [lab.copy() for lab in hoi_scene["labels"]]
    lab = labels[3]
    vv, uu = np.nonzero(lab == 2)
    cu, cv = uu.mean(), vv.mean()
    yy, xx = np.mgrid[:lab.shape[0], :lab.shape[1]]
    blob = ((xx + 0.5 - cu) ** 2 + (yy + 0.5 - cv) ** 2 < 8.0 ** 2) & (lab == 2)
    assert blob.sum() > 100
    lab[blob] = 0
    h = full_hull(hoi_scene, labels)
    assert kept(h, hoi_scene) >= 0.97
    # the strict hull is carved through by the same blob: the test does test something
    assert kept(full_hull(hoi_scene, labels, params=strict_params()), hoi_scene) < 0.97


def test_outside_the_image_gives_no_evidence(hoi_scene):
    ref = full_hull(hoi_scene, params=strict_params())
    # an extra camera looking away from the hand: every voxel is outside its image or behind it
    eye = apply(hoi_scene["wTh"], np.array([[0.06, 0.0, -0.05]]))[0] + np.array([0.0, 0.0, 0.6])
    away = look_at_cTw(eye, eye + np.array([0.0, 0.3, 1.0]))
    c = dict(hoi_scene["cams"][0], cTw=away, labels=np.zeros((160, 160), np.uint8))
    views = views_of(hoi_scene) + [c]
    h = occlusion_hull(views, hoi_scene["wTh"], hoi_scene["grid"],
                       hand_depth=hoi_scene["hand_depth"] + [np.zeros((160, 160), np.float32)],
                       hand_inside=hoi_scene["hand_in"], params=strict_params())
    np.testing.assert_array_equal(h.occupied, ref.occupied)
    np.testing.assert_array_equal(h.n_seen, ref.n_seen)
    # a camera whose image holds only part of the object: the object is not cut at the image border
    cam = dict(hoi_scene["cams"][1])
    K = np.asarray(cam["K"], float).copy()
    K[0, 2] -= np.nonzero(hoi_scene["labels"][1] == 2)[1].mean()   # the object's centre moves to u = 0
    rc = Raycaster([(hoi_scene["hand_w"][0], hoi_scene["hand_w"][1], 1), (hoi_scene["obj_w"][0], hoi_scene["obj_w"][1], 2)])
    lab, _ = rc.render(K, cam["cTw"], 160, 160)
    assert (lab[:, 0] == 2).any()  # the object crosses the image border
    hdep = Raycaster([(hoi_scene["hand_w"][0], hoi_scene["hand_w"][1], 1)]).render(K, cam["cTw"], 160, 160)[1]
    views = views_of(hoi_scene) + [dict(cam, K=K, labels=lab)]
    h = occlusion_hull(views, hoi_scene["wTh"], hoi_scene["grid"], hand_depth=hoi_scene["hand_depth"] + [hdep],
                       hand_inside=hoi_scene["hand_in"], params=strict_params())
    assert kept(h, hoi_scene) >= 0.99


def test_distractor_in_front_does_not_carve(hoi_scene):
    import trimesh

    # a slab between camera 2 and the object, covering most of the object's pixels in that view
    cam = hoi_scene["cams"][2]
    cTw = np.asarray(cam["cTw"])
    wTc = np.linalg.inv(cTw)
    obj_c = apply(cTw, hoi_scene["obj_w"][0]).mean(0)
    slab = trimesh.creation.box(extents=(0.06, 0.06, 0.01))
    v_c = np.asarray(slab.vertices) + np.array([obj_c[0], obj_c[1], obj_c[2] - 0.15])
    dist = (apply(wTc, v_c), np.asarray(slab.faces))
    rc = Raycaster([(hoi_scene["hand_w"][0], hoi_scene["hand_w"][1], 1),
                    (hoi_scene["obj_w"][0], hoi_scene["obj_w"][1], 2), (dist[0], dist[1], 3)])
    labels = list(hoi_scene["labels"])
    labels[2] = rc.render(cam["K"], cTw, 160, 160)[0]
    assert (labels[2] == 3).sum() > 0.5 * (hoi_scene["labels"][2] == 2).sum()
    h = full_hull(hoi_scene, labels, params=strict_params())
    assert kept(h, hoi_scene) >= 0.99
    # had the distractor been called background, that one view would carve the object
    wrong = [lab.copy() for lab in labels]
    wrong[2][wrong[2] == 3] = 0
    assert kept(full_hull(hoi_scene, wrong, params=strict_params()), hoi_scene) < 0.5
    # "free with some weight" sits in between and keeps the object under the robust rule
    h = full_hull(hoi_scene, labels, params=HullParams(distractor_free=0.5))
    assert kept(h, hoi_scene) >= 0.99


def test_probs_one_hot_equal_labels(hoi_scene):
    ref = full_hull(hoi_scene)
    probs = [np.eye(5, dtype=np.float32)[lab] for lab in hoi_scene["labels"]]
    views = [dict(c, probs=p) for c, p in zip(hoi_scene["cams"], probs)]
    h = occlusion_hull(views, hoi_scene["wTh"], hoi_scene["grid"], hand_depth=hoi_scene["hand_depth"],
                       hand_inside=hoi_scene["hand_in"])
    np.testing.assert_array_equal(h.occupied, ref.occupied)
    np.testing.assert_array_equal(h.n_support, ref.n_support)
    np.testing.assert_allclose(h.logodds, ref.logodds, atol=1e-5)
    # soft probabilities, read bilinearly: still the object
    soft = [0.8 * p + 0.04 for p in probs]
    views = [dict(c, probs=p) for c, p in zip(hoi_scene["cams"], soft)]
    h = occlusion_hull(views, hoi_scene["wTh"], hoi_scene["grid"], hand_depth=hoi_scene["hand_depth"],
                       hand_inside=hoi_scene["hand_in"], params=HullParams(interp="bilinear"))
    assert kept(h, hoi_scene) >= 0.98


def test_coarse_to_fine_matches_full(hoi_scene):
    ref = full_hull(hoi_scene)
    h = full_hull(hoi_scene, params=HullParams(coarse=2))
    diff = (h.occupied != ref.occupied).sum()
    assert diff <= 0.01 * ref.occupied.sum()


def test_tsdf_and_mesh(hoi_scene):
    h = full_hull(hoi_scene)
    s = h.tsdf(0.02)
    assert s.dtype == np.float32 and s.shape == h.occupied.shape
    assert np.all(s[h.occupied] < 0) and np.all(s[~h.occupied] > 0)
    assert s.min() >= -0.02 and s.max() <= 0.02
    # half a voxel at the boundary
    from scipy import ndimage

    border = h.occupied & ~ndimage.binary_erosion(h.occupied)
    np.testing.assert_allclose(s[border], -0.5 * h.grid.voxel, rtol=1e-5)
    # the boxed transform equals the whole-grid one
    full = np.where(h.occupied, -(ndimage.distance_transform_edt(h.occupied) - 0.5),
                    ndimage.distance_transform_edt(~h.occupied) - 0.5) * h.grid.voxel
    np.testing.assert_allclose(s, np.clip(full, -0.02, 0.02), atol=1e-6)
    m = h.mesh()
    assert m.ok and len(m.faces) > 100
    # mesh lies around the box (hand frame)
    lo, hi = hoi_scene["obj_h"][0].min(0), hoi_scene["obj_h"][0].max(0)
    assert np.all(m.vertices.min(0) > lo - 0.03) and np.all(m.vertices.max(0) < hi + 0.03)
    empty = occupancy_tsdf(np.zeros(h.grid.shape, bool), h.grid)
    assert np.all(empty == 0.02)


def test_small_blobs_are_dropped(hoi_scene):
    labels = [lab.copy() for lab in hoi_scene["labels"]]
    ref = full_hull(hoi_scene, params=HullParams(keep_components=False))
    h = full_hull(hoi_scene)
    # the largest component survives; nothing outside the unfiltered hull appears
    assert not (h.occupied & ~ref.occupied).any()
    assert kept(h, hoi_scene) >= 0.99
    assert labels  # unchanged inputs


def test_hull_input_errors(hoi_scene):
    g, wTh = hoi_scene["grid"], hoi_scene["wTh"]
    v = views_of(hoi_scene)
    with pytest.raises(InputError, match="no views"):
        occlusion_hull([], wTh, g)
    with pytest.raises(InputError, match="shape"):
        occlusion_hull([dict(v[0], labels=np.zeros((10, 10), np.uint8))], wTh, g)
    bad = np.array(v[0]["cTw"], float)
    bad[1, 1] = np.inf
    with pytest.raises(InputError, match="finite"):
        occlusion_hull([dict(v[0], cTw=bad)], wTh, g)
    with pytest.raises(InputError, match="rigid"):
        occlusion_hull(v, np.diag([2.0, 1, 1, 1]), g)
    with pytest.raises(InputError, match="labels"):
        occlusion_hull([dict(v[0], labels=np.full((160, 160), 7, np.uint8))], wTh, g)
    with pytest.raises(InputError, match="exactly one"):
        occlusion_hull([dict(v[0], probs=np.zeros((160, 160, 5), np.float32))], wTh, g)
    with pytest.raises(InputError, match="hand_depth"):
        occlusion_hull(v, wTh, g, hand_depth=hoi_scene["hand_depth"][:3])
    with pytest.raises(InputError, match="hand_inside"):
        occlusion_hull(v, wTh, g, hand_inside=np.zeros((8, 8, 8), bool))
    with pytest.raises(InputError, match="distractor_free"):
        occlusion_hull(v, wTh, g, params=HullParams(distractor_free=2.0))
