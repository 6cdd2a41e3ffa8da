"""The G-HOP prior (docs/ghop.md): interaction grid, denoiser, DDIM, training, sampling, grasp banks.

Real components throughout: a grasp bank made by the real synthesiser on two procedural objects (32³, the
tiny preset), the real trainers through the CLI, real Result folders read back by the Result reader.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hoi_core.cli.main import main as hoi
from hoi_core.models.ghop import GHOP, ObjectAE, VoxelShuffle, ghop_config


@pytest.fixture(scope="module")
def bank(tmp_path_factory):
    out = tmp_path_factory.mktemp("ghop") / "bank"
    doc = _json_run(["dataset", "grasp-bank", "--out", str(out), "--n", "2", "--grasps", "3", "--res", "32",
                     "--categories", "bottle,can", "--no-progress", "--json"])
    assert doc == {"out": str(out), "written": 2, "samples": 6, "skipped": 0, "failed": 0, "failures": [],
                   "shard": [0, 1], "n": 2}
    return out


def _json_run(argv) -> dict:
    """``hoi ARGV --json`` (in a module fixture, without capsys): exit 0, one JSON object on stdout (issue 17)."""
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert hoi(argv) == 0
    lines = buf.getvalue().splitlines()
    assert len(lines) == 1, lines
    return json.loads(lines[0])


@pytest.fixture(scope="module")
def trained(bank, tmp_path_factory):
    d = tmp_path_factory.mktemp("ghop-runs")
    doc = _json_run(["train", "ghop-ae", "--bank", str(bank), "--out", str(d / "ae"), "--config", "tiny",
                     "--steps", "40", "--log-every", "20", "--quiet", "--json"])
    log = [json.loads(x) for x in (d / "ae" / "log.jsonl").read_text().splitlines()]
    assert doc == {"out": str(d / "ae"), "model": str(d / "ae" / "model.safetensors"), "steps": 40, "last_log": log[-1]}
    doc = _json_run(["train", "ghop", "--bank", str(bank), "--ae", str(d / "ae" / "model.safetensors"),
                     "--out", str(d / "prior"), "--steps", "20", "--log-every", "10", "--ckpt-every", "10",
                     "--quiet", "--json"])
    assert doc["steps"] == 20 and doc["last_log"]["step"] == 20 and doc["model"] == str(d / "prior" / "model.safetensors")
    return d


def test_bank_layout_and_hand_frame(bank):
    from hoi_core.geometry.sdf import mesh_to_tsdf
    from hoi_core.train.grasp_bank import load_samples, read_bank_json

    doc = read_bank_json(bank)
    assert doc["n"] == 2 and doc["res"] == 32 and doc["grasps"] == 3
    files = sorted((bank / "objects").glob("*.npz"))
    assert [f.name for f in files] == ["000000.npz", "000001.npz"]
    with np.load(files[0]) as z:
        meta = json.loads(str(z["meta"]))
        assert meta["category"] in ("bottle", "can")
        T = z["hTo"][0]
        v, f = z["vertices"].astype(np.float64), z["faces"].astype(np.int64)
        # the stored TSDF is the object's mesh mapped into the hand frame by hTo
        from hoi_core.geometry.grid import GridSpec
        grid = GridSpec.from_dict(meta["grid"])
        ref = mesh_to_tsdf(v @ T[:3, :3].T + T[:3, 3], f, grid, meta["trunc"])
        assert np.abs(z["object_tsdf"][0].astype(np.float32) - ref).max() < 1e-4
        assert (z["object_tsdf"][0] < 0).any(), "the grasped object must lie in the hand grid"
    data = load_samples([bank])
    assert data.total == 6 and 1 <= len(data) <= 6 and data.res == 32
    strict = load_samples([bank], max_penetration_mm=1e9, min_contact_regions=0)
    assert len(strict) == 6


def test_bank_resumes_and_refuses_other_settings(bank, tmp_path):
    mtime = (bank / "objects" / "000000.npz").stat().st_mtime_ns
    assert hoi(["dataset", "grasp-bank", "--out", str(bank), "--n", "2", "--grasps", "3", "--res", "32",
                "--categories", "bottle,can", "--no-progress"]) == 0
    assert (bank / "objects" / "000000.npz").stat().st_mtime_ns == mtime
    assert hoi(["dataset", "grasp-bank", "--out", str(bank), "--n", "2", "--grasps", "4", "--res", "32",
                "--categories", "bottle,can", "--no-progress"]) == 2
    other = tmp_path / "notabank"
    other.mkdir()
    (other / "x.txt").write_text("x")
    assert hoi(["dataset", "grasp-bank", "--out", str(other), "--n", "1", "--no-progress"]) == 2
    assert hoi(["dataset", "grasp-bank", "--out", str(tmp_path / "b"), "--n", "1", "--categories", "teapot"]) == 2


def test_voxel_shuffle_layout():
    v = VoxelShuffle(1, 1)
    with torch.no_grad():
        v.conv.weight.zero_()
        v.conv.bias.copy_(torch.arange(8.0))
        y = v(torch.zeros(1, 1, 2, 3, 1))
    assert y.shape == (1, 1, 4, 6, 2)
    # child (a, b, c) of cell (i, j, k) sits at (2i + a, 2j + b, 2k + c); channel index = 4a + 2b + c
    for a in range(2):
        for b in range(2):
            for c in range(2):
                assert float(y[0, 0, 2 + a, 4 + b, c]) == 4 * a + 2 * b + c


def test_hand_channels_round_trip():
    """encode → decode of the hand: the field of a grasp pose gives back its joints (fit on the clipped field)."""
    from hoi_core.hand import limits

    model = GHOP(ghop_config("cpu"))
    pose = torch.from_numpy(limits.sample_pose(np.random.default_rng(3), 2, scale=0.5)).float()
    betas = torch.from_numpy(np.random.default_rng(4).normal(0, 0.5, (2, 10))).float()
    h = model.hand_field(pose, betas)
    assert h.shape == (2, 20, 16, 16, 16) and float(h.min()) >= -1 and float(h.max()) <= 1
    assert float(h.min()) < -0.9 and float(h.max()) == 1.0        # on a joint and beyond the clip
    x = torch.cat([torch.zeros(2, model.cfg.z_channels, 16, 16, 16), h], 1)
    dec = model.decode(x, fit_hand=True, steps=300)
    with torch.no_grad():
        from hoi_core.hand.skeletal import field_joints
        hm = model.hand_model()
        ref = field_joints(hm, hm.keypoints(pose, betas), "keypoints21").double()
    err = (dec["joints"] - ref).norm(dim=-1)
    assert float(err.max()) < 0.004, f"joint error {float(err.max()) * 1000:.1f} mm"


def test_object_channels_round_trip(bank):
    """An autoencoder overfit on one object TSDF decodes it back (sign of nearly every cell)."""
    from hoi_core.train.grasp_bank import load_samples

    torch.manual_seed(0)
    data = load_samples([bank])
    cfg = ghop_config("tiny")
    ae = ObjectAE(cfg)
    x = torch.from_numpy(data.object_tsdf[:1].astype(np.float32) / cfg.trunc).clamp(-1, 1)[:, None]
    opt = torch.optim.Adam(ae.parameters(), 3e-3)
    for _ in range(150):
        loss, logs = ae.loss(x)
        opt.zero_grad()
        loss.backward()
        opt.step()
    model = GHOP(cfg, ae=ae.eval())
    g = model.encode(torch.from_numpy(data.object_tsdf[:1].astype(np.float32)), torch.zeros(1, 45))
    assert g.shape == (1, cfg.channels, 8, 8, 8)
    back = model.decode(g, fit_hand=False)["tsdf"]
    ref = torch.from_numpy(data.object_tsdf[:1].astype(np.float32))
    inside = ref < 0
    assert float(((back < 0) == inside).float().mean()) > 0.97
    assert float(((back < 0) & inside).sum() / inside.sum()) > 0.7


def _structured_grid(model):
    """One interaction grid like the real ones: a grasp pose's hand field and a smooth object blob."""
    from hoi_core.geometry.grid_torch import voxel_centres_n
    from hoi_core.hand import limits

    cfg = model.cfg
    L = cfg.latent_res
    h = model.hand_field(torch.from_numpy(limits.sample_pose(np.random.default_rng(3), 1, scale=0.5)).float())
    p = voxel_centres_n(L).reshape(L, L, L, 3)
    blob = ((p - torch.tensor([0.3, 0.0, -0.2])).norm(dim=-1) - 0.4).clamp(-1, 1) * 2
    return torch.cat([blob[None, None].expand(1, cfg.z_channels, -1, -1, -1), h], 1)


def test_ddim_reaches_a_known_sample():
    """With the exact x₀ in place of the network, DDIM ends on it from any noise (the update is right)."""
    model = GHOP(ghop_config("tiny"))
    x0 = _structured_grid(model)
    s = model.sample(torch.tensor([0]), steps=10, generator=torch.Generator().manual_seed(1),
                     predict_x0=lambda x, t: x0.expand(len(x), -1, -1, -1, -1))
    assert float((s - x0).abs().max()) < 1e-5
    assert float(model.diffusion.alphas_cumprod[-1]) < 1e-4      # pure noise at the end of a 100-step schedule


def test_denoiser_overfits_one_sample():
    """On one interaction grid the loss falls far below its start and DDIM then draws (close to) that grid."""
    torch.manual_seed(0)
    cfg = ghop_config("tiny", cond_drop=0.0)
    model = GHOP(cfg)
    x0 = _structured_grid(model)
    cat = torch.tensor([3])
    opt = torch.optim.Adam(model.unet.parameters(), 3e-3)
    g = torch.Generator().manual_seed(0)
    first = []
    for i in range(300):
        loss, logs = model.loss(x0.expand(8, -1, -1, -1, -1), cat.expand(8), generator=g)
        opt.zero_grad()
        loss.backward()
        opt.step()
        if i < 5:
            first.append(logs["loss"])
    with torch.no_grad():
        last = np.mean([model.loss(x0.expand(8, -1, -1, -1, -1), cat.expand(8), generator=g)[1]["loss"]
                        for _ in range(5)])
    assert last < 0.5 * np.mean(first), (last, first)
    rel = lambda s: float(((s - x0) ** 2).mean() / (x0 ** 2).mean())  # noqa: E731
    s = model.sample(cat, steps=20, guidance=1.0, generator=torch.Generator().manual_seed(5))
    untrained = GHOP(cfg).sample(cat, steps=20, guidance=1.0, generator=torch.Generator().manual_seed(5))
    assert rel(s) < 0.5 < rel(untrained), (rel(s), rel(untrained))


def test_ddim_is_deterministic_for_a_seed():
    torch.manual_seed(0)
    model = GHOP(ghop_config("tiny")).eval()
    for name, p in model.unet.named_parameters():  # the output and residual layers start at zero
        if name.startswith("out.") or ".c2." in name:
            torch.nn.init.normal_(p, std=0.05)
    c = torch.tensor([0, 5])
    a = model.sample(c, steps=8, guidance=2.0, generator=torch.Generator().manual_seed(7))
    b = model.sample(c, steps=8, guidance=2.0, generator=torch.Generator().manual_seed(7))
    d = model.sample(c, steps=8, guidance=2.0, generator=torch.Generator().manual_seed(8))
    assert torch.equal(a, b)
    assert not torch.allclose(a, d)
    # guidance changes the result (the category condition is used)
    e = model.sample(c, steps=8, guidance=0.0, generator=torch.Generator().manual_seed(7))
    assert not torch.allclose(a, e)


def test_training_resumes_exactly(bank, trained, tmp_path):
    from safetensors.torch import load_file

    ae = trained / "ae" / "model.safetensors"
    full = tmp_path / "full"
    part = tmp_path / "part"
    args = ["train", "ghop", "--bank", str(bank), "--log-every", "5", "--ckpt-every", "5", "--quiet"]
    assert hoi(args + ["--ae", str(ae), "--out", str(full), "--steps", "10"]) == 0
    assert hoi(args + ["--ae", str(ae), "--out", str(part), "--steps", "5"]) == 0
    assert hoi(args + ["--out", str(part), "--steps", "10", "--resume"]) == 0
    a, b = load_file(str(full / "model.safetensors")), load_file(str(part / "model.safetensors"))
    assert a.keys() == b.keys()
    assert all(torch.equal(a[k], b[k]) for k in a)
    # wrong uses are clear errors
    assert hoi(args + ["--out", str(part), "--steps", "12"]) == 2                      # no --resume
    assert hoi(args + ["--out", str(tmp_path / "x"), "--steps", "2"]) == 2             # no --ae
    assert hoi(args + ["--ae", str(ae), "--out", str(tmp_path / "y"), "--set", "res=64"]) == 2
    assert not (tmp_path / "x").exists() and not (tmp_path / "y").exists()
    assert hoi(["train", "ghop-ae", "--bank", str(bank), "--out", str(tmp_path / "z"), "--steps", "2"]) == 2  # 32³ bank, 64³ preset


def test_sample_writes_results(trained, tmp_path):
    from hoi_core.result import read_result

    out = tmp_path / "samples"
    ck = str(trained / "prior" / "model.safetensors")
    assert hoi(["prior", "sample", "--category", "can", "--n", "3", "--out", str(out), "--checkpoint", ck,
                "--steps", "5", "--fit-steps", "30"]) == 0
    s = json.loads((out / "summary.json").read_text())
    assert s["n"] == 3 and len(s["samples"]) == 3 and s["diversity_hand_vertex_std_cm"] > 0
    for k in range(3):
        r = read_result(out / f"{k:03d}")
        assert r.source["kind"] == "synthesis" and r.source["method"] == "ghop"
        assert r.object_category == "can" and r.hand is not None and len(r.hand_params["hand_pose"]) == 45
    # same seed → the same samples
    out2 = tmp_path / "again"
    assert hoi(["prior", "sample", "--category", "can", "--n", "3", "--out", str(out2), "--checkpoint", ck,
                "--steps", "5", "--fit-steps", "30"]) == 0
    assert np.array_equal(read_result(out2 / "001").hand.vertices, read_result(out / "001").hand.vertices)
    # bad input: clear errors, nothing written
    assert hoi(["prior", "sample", "--category", "teapot", "--out", str(tmp_path / "t"), "--checkpoint", ck]) == 2
    assert hoi(["prior", "sample", "--category", "can", "--out", str(out), "--checkpoint", ck]) == 2  # not empty
    assert hoi(["prior", "sample", "--category", "can", "--out", str(tmp_path / "u"),
                "--checkpoint", str(trained / "ae" / "model.safetensors")]) == 2                   # wrong kind
    assert not (tmp_path / "t").exists() and not (tmp_path / "u").exists()


def test_diversity_figure():
    from hoi_core.prior.sample import hand_vertex_std_cm

    v = np.zeros((4, 10, 3))
    assert hand_vertex_std_cm(v) == 0.0
    v[:, :, 0] = np.array([0.0, 0.02, 0.0, 0.02])[:, None]        # ±1 cm along x
    assert hand_vertex_std_cm(v) == pytest.approx(1.0)


def test_sds_lowers_the_prior_loss(trained):
    """SDS over articulation and object pose lowers the prior's loss (fixed timesteps and noises)."""
    from hoi_core.grasp.sdf_grid import ObjectSDF
    from hoi_core.objects import sample_object
    from hoi_core.prior.sample import load_prior
    from hoi_core.prior.sds import InteractionEnergy, SDSSettings, propose

    torch.manual_seed(0)
    model, _ = load_prior(trained / "prior" / "model.safetensors")
    obj = sample_object("can", np.random.default_rng(2))
    sdf = ObjectSDF(obj.vertices, obj.faces)
    st = SDSSettings(steps=25, rank_t=(0.3, 0.5, 0.7), rank_noises=2)
    rng = np.random.default_rng(0)
    before = propose(model, obj.vertices, obj.faces, "can", 3, np.random.default_rng(0),
                     SDSSettings(steps=1, lr_pose=1e-9, lr_rot=1e-9, lr_trans=1e-9, rank_t=st.rank_t), sdf=sdf,
                     generator=torch.Generator().manual_seed(3))
    after = propose(model, obj.vertices, obj.faces, "can", 3, rng, st, sdf=sdf,
                    generator=torch.Generator().manual_seed(3))
    assert after["history"][-1][1] < after["history"][0][1]
    assert float(np.mean(after["rank_loss"])) < float(np.mean(before["rank_loss"]))
    # the transform stays rigid and the articulation inside the joint limits
    from hoi_core.hand import limits
    R = after["hTo"][:, :3, :3]
    assert np.allclose(R @ R.transpose(0, 2, 1), np.eye(3), atol=1e-5)
    assert bool(np.all(np.asarray(limits.within(torch.from_numpy(after["hand_pose"])))))
    energy = InteractionEnergy(model, sdf, 0)
    assert energy.tsdf(torch.zeros(1, 3), torch.zeros(1, 3)).shape == (1, 32, 32, 32)


def test_object_frame_conversion_matches_the_synthesiser():
    """(global_orient, transl) from hTo pose the hand like the synthesiser's own oTh convention."""
    from hoi_core.grasp.synthesize import _oTh
    from hoi_core.hand import HandModel
    from hoi_core.prior.sds import random_rotations, to_object_frame

    hm = HandModel.builtin("right")
    be = np.random.default_rng(1).normal(0, 0.5, 10)
    J0 = hm.rest_joints(torch.tensor(be[None], dtype=torch.float32))[0, 0].double().numpy()
    from scipy.spatial.transform import Rotation
    for r in random_rotations(np.random.default_rng(0), 3):
        hTo = np.eye(4)
        hTo[:3, :3] = Rotation.from_rotvec(r).as_matrix()
        hTo[:3, 3] = [0.05, -0.02, 0.01]
        go, tr = to_object_frame(hTo, J0)
        assert np.allclose(_oTh(hm, go, be, tr), np.linalg.inv(hTo), atol=1e-5)


def test_ranking_prefers_a_valid_grasp_over_a_penetrating_one():
    """The shipped prior's ranking loss: a grasp of the synthesiser (what the prior was trained on) scores
    better than the same grasp with the object pushed 2.5 cm into the palm."""
    from hoi_core.grasp import synthesize_grasps
    from hoi_core.grasp.sdf_grid import ObjectSDF
    from hoi_core.objects import CATEGORIES, sample_object
    from hoi_core.prior.sample import load_prior
    from hoi_core.prior.sds import PALM_CENTRE_H, InteractionEnergy, SDSSettings

    model, _ = load_prior()
    wins = 0
    for k, cat in enumerate(("bottle", "can", "box")):
        obj = sample_object(cat, np.random.default_rng([k, 99]))
        g = synthesize_grasps(obj, n=1, rng=k, fast=True, simulate=False, volume=False)[0]
        hTo = np.linalg.inv(g.oTh)
        c_h = hTo[:3, :3] @ (0.5 * (obj.vertices.min(0) + obj.vertices.max(0))) + hTo[:3, 3]
        push = (PALM_CENTRE_H - c_h) / np.linalg.norm(PALM_CENTRE_H - c_h) * 0.025
        energy = InteractionEnergy(model, ObjectSDF(obj.vertices, obj.faces), CATEGORIES.index(cat))
        rot = torch.from_numpy(np.stack([_rotvec(hTo[:3, :3])] * 2)).float()
        trans = torch.from_numpy(np.stack([hTo[:3, 3], hTo[:3, 3] + push])).float()
        theta = torch.from_numpy(np.stack([g.hand_pose] * 2)).float()
        x0 = energy.x0(theta, rot, trans, torch.from_numpy(np.stack([g.betas] * 2)).float())
        loss = energy.rank_loss(x0, SDSSettings(), torch.Generator().manual_seed(0))
        wins += int(loss[0] < loss[1])
    assert wins == 3


def _rotvec(R):
    from scipy.spatial.transform import Rotation
    return Rotation.from_matrix(R).as_rotvec()


def test_half_precision_export(trained, tmp_path):
    """The shipped file is the float16 copy of a training checkpoint; it loads as float32 and predicts the same."""
    from hoi_core.models.ghop import export_half

    src = trained / "prior" / "model.safetensors"
    dst = tmp_path / "ghop_half.safetensors"
    info = export_half(src, dst)
    assert info["dtype"] == "float16" and dst.stat().st_size < 0.6 * src.stat().st_size
    a, _ = GHOP.load(src)
    b, meta = GHOP.load(dst)
    assert meta["info"]["dtype"] == "float16" and next(b.parameters()).dtype == torch.float32
    x = torch.randn(2, a.cfg.channels, 8, 8, 8, generator=torch.Generator().manual_seed(0))
    t, c = torch.tensor([10, 60]), torch.tensor([1, 2])
    with torch.no_grad():
        pa, pb = a.predict(x, t, c)[0], b.predict(x, t, c)[0]
    assert float((pa - pb).abs().max()) < 1e-2 * float(pa.abs().max())
    with pytest.raises(Exception, match="ghop-ae"):
        export_half(trained / "ae" / "model.safetensors", tmp_path / "x.safetensors")


def test_grasp_cli_with_the_prior(trained, tmp_path):
    """`hoi grasp --method ghop`: the prior's proposals go through the synthesiser's own scoring."""
    ck = str(trained / "prior" / "model.safetensors")
    out = tmp_path / "g"
    assert hoi(["grasp", "--category", "can", "--n", "2", "--out", str(out), "--fast", "--no-sim",
                "--method", "ghop", "--prior", ck, "--sds-steps", "3"]) == 0
    doc = json.loads((out / "grasps.json").read_text())
    assert doc["method"] == "ghop" and len(doc["grasps"]) == 2
    assert all(g["init"].startswith("ghop:sds") for g in doc["grasps"])
    assert all("max_penetration_mm" in g["quality"] for g in doc["grasps"])
    # clear errors, nothing written
    for bad in (["--side", "left"], ["--prior-category", "mug"]):
        assert hoi(["grasp", "--category", "can", "--out", str(tmp_path / "bad"), "--fast", "--no-sim",
                    "--method", "ghop", "--prior", ck, "--sds-steps", "2"] + bad) == 2
    assert hoi(["grasp", "--category", "can", "--out", str(tmp_path / "bad"), "--prior", ck]) == 2
    assert not (tmp_path / "bad").exists()
