"""MANO loader on a MANO-format file written by the test (random arrays, no MANO data)."""
from __future__ import annotations

import pickle
import sys
import types

import numpy as np
import pytest
import scipy.sparse
import torch
import trimesh

from hoi_core.hand import HandModel, limits, numpy_hand
from hoi_core.hand.mano import MANOFormatError, closing_faces, load_mano_arrays, read_mano_pickle
from hoi_core.hand.numpy_hand import rodrigues


class Ch:
    """Stand-in for chumpy.ch.Ch when writing the fixture: pickles its __dict__ like chumpy."""

    def __init__(self, x):
        self.x = np.asarray(x)
        self._cache = {}  # chumpy objects carry extra state the loader must ignore


Ch.__module__ = "chumpy.ch"


def _open_hand(rng):
    """A hand-like open surface: the built-in hand with the wrist end cut off (a hole)."""
    a = numpy_hand.builtin_arrays("right")
    V, F = a["template"], a["faces"]
    keep = V[F].min(axis=1)[:, 0] > -0.015  # drop faces behind x = -1.5 cm: opens the wrist
    F = F[keep]
    used = np.unique(F)
    remap = -np.ones(len(V), dtype=np.int64)
    remap[used] = np.arange(len(used))
    return V[used], remap[F], a["weights"][used]


def write_mano_fixture(path, rng, extra=None):
    V, F, W = _open_hand(rng)
    n = len(V)
    Jr = rng.random((16, n)) * (rng.random((16, n)) < 0.02)
    Jr /= Jr.sum(1, keepdims=True)
    data = {
        "v_template": Ch(V),
        "shapedirs": Ch(rng.normal(scale=1e-3, size=(n, 3, 10))),
        "posedirs": rng.normal(scale=1e-3, size=(n, 3, 135)),
        "J_regressor": scipy.sparse.csc_matrix(Jr),
        "weights": W,
        "kintree_table": np.array([[4294967295, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14],
                                   list(range(16))], dtype=np.int64),
        "f": F.astype(np.uint32),
        "hands_components": np.linalg.qr(rng.normal(size=(45, 45)))[0].T,
        "hands_mean": rng.normal(scale=0.1, size=45),
        "bs_style": "lbs", "bs_type": "lrotmin",
    }
    if extra:
        data.update(extra)
    pkg, fake = types.ModuleType("chumpy"), types.ModuleType("chumpy.ch")
    fake.Ch = Ch
    pkg.ch = fake
    assert "chumpy" not in sys.modules  # chumpy is not installed; only the stand-in is used
    sys.modules.update({"chumpy": pkg, "chumpy.ch": fake})
    try:
        path.write_bytes(pickle.dumps(data, protocol=2))
    finally:
        del sys.modules["chumpy"], sys.modules["chumpy.ch"]
    return data, V, F, W, Jr


@pytest.fixture()
def fixture(tmp_path):
    rng = np.random.default_rng(0)
    p = tmp_path / "MANO_RIGHT.pkl"
    data, V, F, W, Jr = write_mano_fixture(p, rng)
    return p, data, V, F, W, Jr


def test_round_trip_arrays(fixture):
    p, data, V, F, W, Jr = fixture
    assert "chumpy" not in sys.modules
    d = read_mano_pickle(p)
    np.testing.assert_array_equal(d["v_template"], V)
    np.testing.assert_array_equal(d["shapedirs"], data["shapedirs"].x)
    np.testing.assert_allclose(d["J_regressor"], Jr, atol=1e-15)
    assert d["bs_style"] == "lbs"
    a = load_mano_arrays(p)
    assert a["side"] == "right" and a["joints_template"].shape == (16, 3)
    np.testing.assert_allclose(a["joints_template"], Jr @ V, atol=1e-12)


def test_forward_matches_mano_formula(fixture):
    """Zero pose = template; a random pose = MANO's blend (shape, posedirs, LBS) computed here."""
    p, data, V, F, W, Jr = fixture
    m = HandModel.from_mano(p, dtype=torch.float64)
    out0 = m()
    np.testing.assert_allclose(out0.vertices[0].numpy(), V, atol=1e-12)
    rng = np.random.default_rng(1)
    hp = limits.sample_pose(rng, 1)[0]
    go = rng.normal(size=3)
    be = rng.normal(size=10)
    tr = rng.normal(size=3) * 0.1
    out = m(*(torch.tensor(x[None]) for x in (go, hp, be, tr)))
    # reference computed step by step, MANO style
    S, P = data["shapedirs"].x, data["posedirs"]
    vs = V + S @ be
    J = Jr @ vs
    R = rodrigues(np.concatenate([go, hp]).reshape(16, 3))
    vp = vs + P @ (R[1:] - np.eye(3)).reshape(135)
    par = [-1, 0, 1, 2, 0, 4, 5, 0, 7, 8, 0, 10, 11, 0, 13, 14]
    G = [None] * 16
    for j in range(16):
        L = np.eye(4)
        L[:3, :3] = R[j]
        L[:3, 3] = J[j] - (J[par[j]] if j else 0)
        G[j] = L if j == 0 else G[par[j]] @ L
    A = [g @ np.block([[np.eye(3), -J[j][:, None]], [np.zeros((1, 3)), np.ones((1, 1))]])
         for j, g in enumerate(G)]
    T = np.einsum("vj,jab->vab", W, np.stack(A))
    ref = np.einsum("vab,vb->va", T[:, :3, :3], vp) + T[:, :3, 3] + tr
    np.testing.assert_allclose(out.vertices[0].numpy(), ref, atol=1e-10)
    np.testing.assert_allclose(out.joints16[0].numpy(), np.stack([g[:3, 3] for g in G]) + tr,
                               atol=1e-10)
    # numpy path gives the same with posedirs
    v_np, j_np = numpy_hand.forward_numpy(load_mano_arrays(p), go, hp, be, tr)
    np.testing.assert_allclose(v_np, ref, atol=1e-10)
    # MANO's PCA pose space
    assert m.pca.n_components == 45
    np.testing.assert_allclose(m.pca.decode(np.zeros(45)), data["hands_mean"])


def test_closing_faces_make_watertight(fixture):
    p, _data, V, F, _W, _Jr = fixture
    assert not trimesh.Trimesh(V, F, process=False).is_watertight
    m = HandModel.from_mano(p)
    closed = trimesh.Trimesh(V, m.faces_closed, process=False)
    assert closed.is_watertight and closed.is_winding_consistent
    assert len(m.faces_closed) == len(F) + len(closing_faces(F))
    assert closing_faces(m.faces_closed).shape == (0, 3)


def test_refuses_unexpected_class(tmp_path):
    rng = np.random.default_rng(2)
    p = tmp_path / "evil.pkl"
    import collections
    write_mano_fixture(p, rng, extra={"payload": collections.OrderedDict(a=1)})
    with pytest.raises(MANOFormatError, match="collections.OrderedDict"):
        read_mano_pickle(p)

    class Boom:
        def __reduce__(self):
            import os
            return (os.system, ("echo hacked",))

    q = tmp_path / "boom.pkl"
    q.write_bytes(pickle.dumps({"v_template": Boom()}, protocol=2))
    with pytest.raises(MANOFormatError, match=r"refusing to load class (posix|os|nt)\.system"):
        HandModel.from_mano(q)


def test_bad_files(tmp_path):
    with pytest.raises(MANOFormatError.__mro__[1], match="not found"):
        read_mano_pickle(tmp_path / "missing.pkl")
    bad = tmp_path / "bad.pkl"
    bad.write_bytes(b"not a pickle")
    with pytest.raises(MANOFormatError, match="not a readable"):
        read_mano_pickle(bad)
    short = tmp_path / "short.pkl"
    short.write_bytes(pickle.dumps({"v_template": np.zeros((5, 3))}, protocol=2))
    with pytest.raises(MANOFormatError, match="missing 'shapedirs'"):
        load_mano_arrays(short)


def test_mano_hand_frame(fixture):
    """wTh maps the h-frame hand to the posed world hand; mTh is a rigid rest frame."""
    from hoi_core.hand import frames
    from hoi_core.hand.skeleton import reorder_keypoints
    p = fixture[0]
    m = HandModel.from_mano(p, dtype=torch.float64)
    rng = np.random.default_rng(6)
    go, tr = torch.tensor(rng.normal(size=(1, 3))), torch.tensor(rng.normal(size=(1, 3)))
    hp = torch.tensor(limits.sample_pose(rng, 1))
    world = m(go, hp, None, tr).vertices
    h = frames.transform_points(frames.inverse(frames.mTh(m)), m(None, hp).vertices)
    torch.testing.assert_close(frames.transform_points(frames.wTh(m, go, None, tr), h), world,
                               atol=1e-10, rtol=0)
    M = frames.mTh(m)[0, :3, :3].numpy()
    np.testing.assert_allclose(M.T @ M, np.eye(3), atol=1e-12)
    j = m().joints[0].numpy()
    ho3d = reorder_keypoints(j, "ho3d")
    np.testing.assert_allclose(ho3d[:16], m().joints16[0].numpy())
