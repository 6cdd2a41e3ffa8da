"""Samplers: camera rigs, lights, materials, world, clutter placement (no hand model needed)."""
from __future__ import annotations

import math

import numpy as np
import pytest

from hoi_core.errors import InputError
from hoi_core.scene import sample as smp
from hoi_core.scene import spec


def _project(cam, X):
    K, cTw = np.asarray(cam["K"]), np.asarray(cam["cTw"])
    p = X @ cTw[:3, :3].T + cTw[:3, 3]
    uv = (p @ K.T)[:, :2] / p[:, 2:3]
    return uv, p[:, 2]


def _centre(cam):
    cTw = np.asarray(cam["cTw"])
    return -cTw[:3, :3].T @ cTw[:3, 3]


@pytest.mark.parametrize("seed", range(6))
def test_dexycb_rig_looks_at_the_wrist(seed):
    rng = np.random.default_rng(seed)
    wrist = np.array([0.02, -0.01, 0.12])
    hand_c = wrist + np.array([0.08, 0.02, 0.0])
    cams = smp.sample_rig(rng, wrist, hand_c, "dexycb", 8, 256, 192)
    assert len(cams) == 8 and len({c["name"] for c in cams}) == 8
    az = []
    for cam in cams:
        spec._camera(cam, "cam")  # valid SceneSpec camera (rigid cTw, OpenCV K)
        C = _centre(cam)
        d = np.linalg.norm(C - wrist)
        assert 0.5 - 1e-9 <= d <= 1.2 + 1e-9
        assert C[2] >= 0.15 - 1e-6, "camera below the table"
        # the optical axis passes within a few cm of the wrist region
        z_axis = np.asarray(cam["cTw"])[2, :3]
        to_wrist = wrist - C
        off = np.linalg.norm(np.cross(z_axis, to_wrist))
        assert off < 0.045, off
        (u, v), depth = _project(cam, wrist[None])[0][0], _project(cam, wrist[None])[1][0]
        assert depth > 0 and 0 <= u < 256 and 0 <= v < 192
        K = np.asarray(cam["K"])
        hfov = 2 * math.degrees(math.atan(128 / K[0, 0]))
        assert 40 - 1e-6 <= hfov <= 70 + 1e-6
        assert abs(K[0, 2] - 128) < 8 and abs(K[1, 2] - 96) < 8
        # world up appears (roughly) up in the image: roll only a few degrees
        up_img = _project(cam, np.stack([wrist, wrist + [0, 0, 0.05]]))[0]
        dv = up_img[1] - up_img[0]
        assert dv[1] < 0 and abs(math.degrees(math.atan2(dv[0], -dv[1]))) < 30
        az.append(math.atan2(C[1] - wrist[1], C[0] - wrist[0]))
    # cameras surround the hand: no azimuth gap larger than 2 × the even spacing
    az = np.sort(np.mod(az, 2 * math.pi))
    gaps = np.diff(np.concatenate([az, az[:1] + 2 * math.pi]))
    assert gaps.max() < 2 * (2 * math.pi / 8)
    # mostly the upper hemisphere
    elev = [math.asin((_centre(c) - wrist)[2] / np.linalg.norm(_centre(c) - wrist)) for c in cams]
    assert sum(e > 0 for e in elev) >= 5


def test_rig_is_deterministic_and_seed_dependent():
    a = smp.sample_rig(np.random.default_rng(3), [0, 0, 0.1], None, "dexycb", 8)
    b = smp.sample_rig(np.random.default_rng(3), [0, 0, 0.1], None, "dexycb", 8)
    c = smp.sample_rig(np.random.default_rng(4), [0, 0, 0.1], None, "dexycb", 8)
    assert a == b and a != c


def test_obman_rig_is_close_and_centred_on_the_hand():
    for seed in range(5):
        hand_c = np.array([0.05, 0.0, 0.2])
        (cam,) = smp.sample_rig(np.random.default_rng(seed), [0, 0, 0.2], hand_c, "obman", 1, 128, 128)
        d = np.linalg.norm(_centre(cam) - hand_c)
        assert 0.34 <= d <= 0.61
        uv, _ = _project(cam, hand_c[None])
        assert np.all(np.abs(uv[0] - 64) < 10)


def test_rig_rejects_bad_arguments():
    with pytest.raises(InputError, match="rig"):
        smp.sample_rig(np.random.default_rng(0), [0, 0, 0.1], kind="kinect")
    with pytest.raises(InputError, match="views"):
        smp.sample_rig(np.random.default_rng(0), [0, 0, 0.1], n_views=0)


def test_no_camera_below_the_table_even_for_a_low_hand():
    for seed in range(10):
        cams = smp.sample_rig(np.random.default_rng(seed), [0, 0, 0.02], None, "dexycb", 8, table_z=0.0)
        assert min(_centre(c)[2] for c in cams) >= 0.15 - 1e-6


def test_materials_lights_world_are_valid_and_varied():
    rng = np.random.default_rng(0)
    skins = [smp.skin_material(rng) for _ in range(40)]
    lum = [0.2126 * m["base_color"][0] + 0.7152 * m["base_color"][1] + 0.0722 * m["base_color"][2] for m in skins]
    assert max(lum) / min(lum) > 4, "skin tones should span light to dark"
    for m in skins:
        spec._material(m, "m")
        r, g, b = m["base_color"]
        assert r > g > b, "skin is red > green > blue"
    mats = [smp.object_material(rng) for _ in range(60)]
    kinds = {None if m["texture"] is None else m["texture"]["kind"] for m in mats}
    assert kinds == {None, "checker", "noise", "wave", "image"}
    images = {m["texture"]["image"] for m in mats if m["texture"] and m["texture"]["kind"] == "image"}
    assert len(images) >= 4 and all(i.startswith("skimage:") for i in images)
    for m in mats + [smp.table_material(rng) for _ in range(10)]:
        spec._material(m, "m")
    for _ in range(20):
        target = np.array([0.0, 0.0, 0.1])
        lights = smp.sample_lights(rng, target)
        assert 1 <= len(lights) <= 3
        for li in lights:
            wTl = np.asarray(spec._rigid(li["wTl"], "l"))
            assert wTl[2, 3] > target[2]
            # the light's -z axis points at the target
            to_t = (target - wTl[:3, 3]) / np.linalg.norm(target - wTl[:3, 3])
            np.testing.assert_allclose(-wTl[:3, 2], to_t, atol=1e-9)
        w = smp.sample_world(rng)
        assert w["image"] is None or w["image"].split(":")[1] in spec.SKIMAGE_IMAGES


def test_skimage_pictures_used_by_the_samplers_load_offline():
    import skimage.data

    for name in set(smp.OBJECT_IMAGES + smp.TABLE_IMAGES + smp.WORLD_IMAGES + spec.SKIMAGE_IMAGES):
        assert name in spec.SKIMAGE_IMAGES
        img = getattr(skimage.data, name)()
        assert img.ndim in (2, 3) and min(img.shape[:2]) >= 100


def test_distractors_stand_on_the_table_without_overlap():
    rng = np.random.default_rng(1)
    keep = [(np.array([0.0, 0.0]), 0.12)]
    placed, missed = smp.place_distractors(rng, 4, ["can", "box", "ball"], keep, table_size=(1.2, 1.2))
    assert len(placed) + missed == 4 and len(placed) >= 3
    discs = list(keep)
    for obj, wTo in placed:
        v = obj.vertices @ wTo[:3, :3].T + wTo[:3, 3]
        assert abs(v[:, 2].min()) < 1e-9  # resting on the table top
        assert np.all(np.abs(v[:, :2]) <= 0.6 + 1e-9)
        c, r = smp.xy_disc(v)
        for c2, r2 in discs:
            assert np.linalg.norm(c - c2) >= r + r2 - 1e-9
        discs.append((c, r))


def _posed(model, p):
    import torch

    t = {k: torch.tensor(np.asarray(v, np.float32))[None] for k, v in p.items()}
    with torch.no_grad():
        out = model(**t)
        J0 = model(betas=t["betas"]).joints[0, 0].double().numpy()
    return out.vertices[0].double().numpy(), out.joints[0].double().numpy(), J0


@pytest.mark.parametrize("side,wrist", [("right", (0.0, 0.0, 0.0)), ("left", (0.0, 0.0, 0.0)),
                                        ("right", (0.09, 0.007, 0.006))])
def test_params_to_world_poses_the_hand_moved_by_wTx(side, wrist):
    """Posing the hand with ``params_to_world(p, wTx, J0)`` gives ``wTx`` applied to the hand posed
    with ``p`` (vertices and joints), for random poses, shapes and rigid ``wTx``; also for a hand
    whose rest wrist is not at the origin (MANO's is near (0.09, 0.007, 0.006)), where the global
    rotation acts about J0 rather than the origin."""
    from hoi_core.hand import HandModel

    model = HandModel.builtin(side)
    if any(wrist):
        arrays = dict(model.arrays)
        arrays["template"] = np.asarray(arrays["template"]) + np.asarray(wrist)
        arrays["joints_template"] = np.asarray(arrays["joints_template"]) + np.asarray(wrist)
        model = HandModel(arrays, name="moved")
    model.eval()
    rng = np.random.default_rng(0)
    for _ in range(3):
        p = {"global_orient": rng.normal(0.0, 1.0, 3), "hand_pose": rng.normal(0.0, 0.2, 45),
             "betas": rng.normal(0.0, 0.5, 10), "transl": rng.normal(0.0, 0.1, 3)}
        wTx = smp._rigid(smp._rotvec_to_matrix(rng.normal(size=3)), rng.normal(0.0, 0.3, 3))
        v_x, j_x, J0 = _posed(model, p)
        q = smp.params_to_world(p, wTx, J0)
        v_w, j_w, J0_w = _posed(model, q)
        np.testing.assert_allclose(v_w, smp._apply(wTx, v_x), atol=2e-6)
        np.testing.assert_allclose(j_w, smp._apply(wTx, j_x), atol=2e-6)
        np.testing.assert_allclose(J0_w, J0)  # the rest pose does not move
        np.testing.assert_array_equal(q["hand_pose"], p["hand_pose"])
        np.testing.assert_array_equal(q["betas"], p["betas"])


def test_cylindrical_uv_in_unit_square():
    v, _ = spec.icosphere(0.05, 1)
    uv = smp.cylindrical_uv(v)
    assert uv.shape == (len(v), 2) and uv.min() >= 0 and uv.max() <= 1
