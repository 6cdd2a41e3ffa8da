"""The built-in hand: arrays, forward kinematics, skinning, shape, watertightness, mirror."""
from __future__ import annotations

import numpy as np
import pytest
import torch
import trimesh

from hoi_core.hand import KEYPOINT_NAMES, JOINT_NAMES, HandModel, limits, numpy_hand, poses
from hoi_core.hand.numpy_hand import rodrigues


@pytest.fixture(scope="module")
def right():
    return HandModel.builtin("right", dtype=torch.float64)


@pytest.fixture(scope="module")
def arrays():
    return numpy_hand.builtin_arrays("right")


def _t(x):
    return torch.as_tensor(np.asarray(x), dtype=torch.float64)


def test_arrays_contract(arrays):
    V = len(arrays["template"])
    assert 1000 <= V <= 5000
    assert arrays["faces"].dtype == np.int64 and arrays["faces"].shape[1] == 3
    assert arrays["weights"].shape == (V, 16)
    np.testing.assert_allclose(arrays["weights"].sum(1), 1.0, atol=1e-9)
    assert (arrays["weights"] >= 0).all()
    assert arrays["joints_template"].shape == (16, 3)
    assert arrays["parents"].tolist() == [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14]
    assert arrays["shapedirs"].shape == (V, 3, 10)
    assert arrays["tips"].shape == (5,)
    assert len(JOINT_NAMES) == 16 and len(KEYPOINT_NAMES) == 21
    np.testing.assert_allclose(arrays["joints_template"][0], 0.0)


def test_shapes_dtypes_and_zero_pose(right, arrays):
    out = right(global_orient=torch.zeros(2, 3, dtype=torch.float64))
    V = len(arrays["template"])
    assert out.vertices.shape == (2, V, 3) and out.joints.shape == (2, 21, 3)
    assert out.vertices.dtype == torch.float64
    assert right.faces.dtype == np.int64
    np.testing.assert_allclose(out.vertices[0].numpy(), arrays["template"], atol=1e-12)
    out32 = HandModel.builtin()()
    assert out32.vertices.dtype == torch.float32 and out32.vertices.shape == (1, V, 3)
    np.testing.assert_allclose(out32.vertices[0].numpy(), arrays["template"], atol=1e-6)


def test_size_and_frame(right):
    j = right().joints[0].numpy()
    # wrist at the origin, middle MCP on +x, middle tip 17-20 cm away, thumb on +y (right hand)
    np.testing.assert_allclose(j[0], 0.0, atol=1e-12)
    np.testing.assert_allclose(j[9][1:], 0.0, atol=1e-12)
    assert 0.17 <= np.linalg.norm(j[12] - j[0]) <= 0.20
    assert j[4][1] > 0.05 and j[20][1] < -0.03
    # back of the hand faces +z: the fist curls toward -z
    v, jf = numpy_hand.forward_numpy(numpy_hand.builtin_arrays(), hand_pose=poses.PRESETS["fist"])
    assert jf[8][2] < -0.01 and jf[8][0] < j[8][0] - 0.05


def test_forward_kinematics_by_hand(right, arrays):
    """Bend index MCP and PIP, rotate the root, translate: compare joints with hand-made rotations."""
    r_mcp = np.array([0.1, 0.7, -0.2])
    r_pip = np.array([0.0, 0.9, 0.1])
    go = np.array([0.3, -0.4, 0.5])
    tr = np.array([0.1, -0.2, 0.3])
    hp = np.zeros(45)
    hp[0:3] = r_mcp
    hp[3:6] = r_pip
    out = right(_t(go[None]), _t(hp[None]), None, _t(tr[None]))
    J = arrays["joints_template"]
    Rg = rodrigues(go)
    R1 = Rg @ rodrigues(r_mcp)
    R2 = R1 @ rodrigues(r_pip)
    p1 = Rg @ J[1]
    p2 = p1 + R1 @ (J[2] - J[1])
    p3 = p2 + R2 @ (J[3] - J[2])
    j = out.joints[0].numpy()
    np.testing.assert_allclose(j[5], p1 + tr, atol=1e-10)
    np.testing.assert_allclose(j[6], p2 + tr, atol=1e-10)
    np.testing.assert_allclose(j[7], p3 + tr, atol=1e-10)
    np.testing.assert_allclose(j[9], Rg @ J[4] + tr, atol=1e-10)  # middle MCP: root only
    # the fingertip vertex is the weighted blend of its parts' rigid motions
    v = int(arrays["tips"][1])
    w = arrays["weights"][v]
    assert set(np.nonzero(w)[0]) <= {0, 1, 2, 3} and w[3] > 0.9
    Rs = [Rg, R1, R2, R2 @ rodrigues(np.zeros(3))]
    pos = [np.zeros(3), p1, p2, p3]
    t = arrays["template"][v]
    expect = sum(w[j] * (Rs[j] @ (t - J[j]) + pos[j]) for j in range(4)) + tr
    np.testing.assert_allclose(out.vertices[0, v].numpy(), expect, atol=1e-10)
    np.testing.assert_allclose(j[8], expect, atol=1e-10)


def test_numpy_equals_torch(right):
    rng = np.random.default_rng(3)
    hp = limits.sample_pose(rng, 3)
    go, be, tr = rng.normal(size=(3, 3)), rng.normal(size=(3, 10)), rng.normal(size=(3, 3))
    for side in ("right", "left"):
        m = HandModel.builtin(side, dtype=torch.float32)
        v, j = numpy_hand.forward_numpy(numpy_hand.builtin_arrays(side), go, hp, be, tr)
        o = m(*(torch.tensor(x, dtype=torch.float32) for x in (go, hp, be, tr)))
        np.testing.assert_allclose(o.vertices.numpy(), v, atol=1e-5)
        np.testing.assert_allclose(o.joints.numpy(), j, atol=1e-5)
    v1, j1 = numpy_hand.forward_numpy(numpy_hand.builtin_arrays(), hand_pose=hp[0])
    assert v1.ndim == 2 and j1.shape == (21, 3)


def _mesh(v, f):
    return trimesh.Trimesh(v, f, process=False)


def test_template_watertight(arrays):
    m = _mesh(arrays["template"], arrays["faces"])
    assert m.is_watertight and m.is_winding_consistent and m.euler_number == 2
    assert m.volume > 2e-4  # m^3, outward normals (positive volume)


@pytest.mark.parametrize("name", sorted(poses.PRESETS))
def test_posed_watertight_no_collapse(arrays, name):
    v, _ = numpy_hand.forward_numpy(arrays, hand_pose=poses.PRESETS[name])
    m = _mesh(v, arrays["faces"])
    assert m.is_watertight and m.is_winding_consistent
    rest = _mesh(arrays["template"], arrays["faces"])
    # no collapse: edges keep their length within a factor, volume kept within 12 %
    e0 = rest.edges_unique_length
    e1 = np.linalg.norm(v[rest.edges_unique[:, 0]] - v[rest.edges_unique[:, 1]], axis=1)
    assert (e1 / e0).min() > 0.2 and (e1 / e0).max() < 3.0
    assert abs(m.volume / rest.volume - 1.0) < 0.12


def test_random_poses_within_limits_keep_volume(arrays):
    hp = limits.sample_pose(np.random.default_rng(11), 4)
    vol0 = _mesh(arrays["template"], arrays["faces"]).volume
    for p in hp:
        v, _ = numpy_hand.forward_numpy(arrays, hand_pose=p)
        assert abs(_mesh(v, arrays["faces"]).volume / vol0 - 1.0) < 0.15


def test_betas_change_proportions(arrays):
    j0 = numpy_hand.forward_numpy(arrays)[1]
    length0 = np.linalg.norm(j0[12])
    b = np.zeros(10)
    b[0] = 3.0
    v, j = numpy_hand.forward_numpy(arrays, betas=b)
    assert 1.15 < np.linalg.norm(j[12]) / length0 < 1.21  # 6 % per unit of beta 0
    b = np.zeros(10)
    b[1] = 2.0
    j = numpy_hand.forward_numpy(arrays, betas=b)[1]
    w0 = j0[5][1] - j0[17][1]
    assert (j[5][1] - j[17][1]) / w0 == pytest.approx(1.14, rel=1e-6)
    b = np.zeros(10)
    b[3] = 2.0
    j = numpy_hand.forward_numpy(arrays, betas=b)[1]
    assert np.linalg.norm(j[12] - j[9]) / np.linalg.norm(j0[12] - j0[9]) > 1.10
    # every beta moves the surface, and a shaped hand stays watertight at +-3
    for k in range(10):
        b = np.zeros(10)
        b[k] = 3.0
        vk, _ = numpy_hand.forward_numpy(arrays, betas=b, hand_pose=poses.PRESETS["fist"])
        assert np.abs(vk - numpy_hand.forward_numpy(arrays, hand_pose=poses.PRESETS["fist"])[0]).max() > 1e-3
        assert _mesh(vk, arrays["faces"]).is_watertight


def test_left_is_mirror_of_right():
    rng = np.random.default_rng(5)
    hp = limits.sample_pose(rng, 2)
    go = rng.normal(size=(2, 3))
    be = rng.normal(size=(2, 10))
    tr = rng.normal(size=(2, 3))
    R, L = HandModel.builtin("right", torch.float64), HandModel.builtin("left", torch.float64)
    o_r = R(_t(go), _t(hp), _t(be), _t(tr))
    o_l = L(_t(limits.mirror_pose(go)), _t(limits.mirror_pose(hp)), _t(be),
            _t(tr * [1, -1, 1]))
    M = torch.tensor([1.0, -1.0, 1.0], dtype=torch.float64)
    torch.testing.assert_close(o_l.vertices, o_r.vertices * M, atol=1e-10, rtol=0)
    torch.testing.assert_close(o_l.joints, o_r.joints * M, atol=1e-10, rtol=0)
    # thumb on -y for the left hand; left mesh is watertight with outward normals
    assert L().joints[0, 4, 1] < -0.05
    m = trimesh.Trimesh(L.template.numpy(), L.faces, process=False)
    assert m.is_watertight and m.volume > 0


def test_gradients_reach_pose_and_shape(right):
    hp = torch.tensor(poses.PRESETS["pinch"][None], requires_grad=True)
    go = torch.zeros(1, 3, dtype=torch.float64, requires_grad=True)
    be = torch.zeros(1, 10, dtype=torch.float64, requires_grad=True)
    out = right(go, hp, be)
    (out.vertices.square().sum() + out.joints.square().sum()).backward()
    assert torch.isfinite(hp.grad).all() and hp.grad.abs().sum() > 0
    assert be.grad.abs().min() > 0 and go.grad.abs().sum() > 0
    # gradient at exactly zero pose is finite too
    hp0 = torch.zeros(1, 45, dtype=torch.float64, requires_grad=True)
    right(hand_pose=hp0).joints.sum().backward()
    assert torch.isfinite(hp0.grad).all() and hp0.grad.abs().sum() > 0


def test_determinism():
    a = numpy_hand._build_right()
    b = numpy_hand.builtin_arrays("right")
    for k in ("template", "weights", "shapedirs", "tips"):
        np.testing.assert_array_equal(a[k], b[k])
    s1 = limits.sample_pose(np.random.default_rng(7), 5)
    s2 = limits.sample_pose(7, 5)
    np.testing.assert_array_equal(s1, s2)


def test_bad_inputs(right):
    with pytest.raises(ValueError, match="hand_pose"):
        right(hand_pose=torch.zeros(1, 44))
    with pytest.raises(ValueError, match="NaN"):
        numpy_hand.forward_numpy(numpy_hand.builtin_arrays(), betas=np.full(10, np.nan))
    with pytest.raises(ValueError, match="side"):
        numpy_hand.builtin_arrays("middle")


@pytest.mark.parametrize("device", ["cpu"] + (["cuda"] if torch.cuda.is_available() else []))
def test_device_forward_matches_numpy(device):
    """The torch model on each available device (CPU always, CUDA where present) equals the
    torch-free numpy forward."""
    pose = np.asarray(poses.PRESETS["fist"], dtype=np.float64)
    m = HandModel.builtin().to(device)
    out = m(hand_pose=torch.tensor(pose[None], dtype=torch.float32, device=device))
    v_ref, _ = numpy_hand.forward_numpy(numpy_hand.builtin_arrays(), hand_pose=pose)
    np.testing.assert_allclose(out.vertices[0].cpu().numpy(), v_ref, atol=1e-5, rtol=0)


def test_numpy_path_imports_no_torch_scipy_trimesh():
    import subprocess
    import sys
    code = ("import sys; from hoi_core.hand import numpy_hand, poses, limits; "
            "v, j = numpy_hand.forward_numpy(numpy_hand.builtin_arrays('left'), "
            "hand_pose=poses.PRESETS['fist']); "
            "bad = [m for m in ('torch', 'scipy', 'trimesh', 'bpy') if m in sys.modules]; "
            "print(bad); assert not bad, bad")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr + r.stdout
