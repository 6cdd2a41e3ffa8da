"""P-VQ-VAE: shapes, nearest-code quantisation, dead-code restart, overfitting one analytic SDF,
near-surface vs dense decoding, the empty-space code, checkpoints."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hoi_core.errors import InputError
from hoi_core.models.checkpoint import load_checkpoint, read_header
from hoi_core.models.configs import PVQVAE_PRESETS, pvqvae_config
from hoi_core.models.pvqvae import PVQVAE, Quantizer, sample_queries, voxel_centres_n


def sphere_tsdf(res: int, radius=0.07, centre=(0.06, 0.0, -0.03), trunc=0.02):
    from hoi_core.geometry.grid import hand_grid
    p = hand_grid(res).points(flat=True)
    s = np.linalg.norm(p - np.asarray(centre), axis=1) - radius
    return torch.from_numpy(np.clip(s, -trunc, trunc).reshape(res, res, res).astype(np.float32))


def box_tsdf(res: int, half=(0.05, 0.03, 0.02), centre=(0.08, 0.01, -0.04), trunc=0.02):
    from hoi_core.geometry.grid import hand_grid
    p = hand_grid(res).points(flat=True) - np.asarray(centre)
    q = np.abs(p) - np.asarray(half)
    s = np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)
    return torch.from_numpy(np.clip(s, -trunc, trunc).reshape(res, res, res).astype(np.float32))


def test_presets_match_paper_and_validate():
    paper = pvqvae_config("paper")
    assert (paper.res, paper.patch, paper.n_patches, paper.K, paper.V, paper.mlp_layers) == (128, 16, 8, 512, 128, 5)
    cpu = pvqvae_config("cpu")
    assert (cpu.res, cpu.patch, cpu.n_patches) == (64, 8, 8)
    with pytest.raises(InputError, match="multiple of patch"):
        pvqvae_config("cpu", res=60)
    with pytest.raises(InputError, match="enc_channels"):
        pvqvae_config("cpu", enc_channels=(8, 16))
    with pytest.raises(InputError, match="unknown P-VQ-VAE preset"):
        pvqvae_config("huge")


def test_shapes_and_patch_independence():
    torch.manual_seed(0)
    m = PVQVAE("tiny").eval()
    R, n = m.cfg.res, m.cfg.n_patches
    x = torch.rand(2, R, R, R) * 2 - 1
    z = m.encode(x)
    assert z.shape == (2, m.cfg.V, n, n, n)
    # patches are encoded alone: changing one patch changes exactly one latent cell
    x2 = x.clone()
    P = m.cfg.patch
    x2[1, P:2 * P, 0:P, 2 * P:3 * P] = 1.0
    d = (m.encode(x2) - z).abs().sum(1)
    changed = (d > 1e-6).nonzero().tolist()
    assert changed == [[1, 1, 0, 2]]
    pts = voxel_centres_n(R)[None, :100].expand(2, -1, -1)
    pred, idx, l_cb, l_commit, flat = m(x, pts)
    assert pred.shape == (2, 100) and idx.shape == (2, n, n, n) and flat.shape == (2 * n ** 3, m.cfg.V)
    with pytest.raises(InputError, match="expected shape"):
        m.encode_indices(torch.zeros(1, R + 1, R + 1, R + 1))


def test_quantisation_picks_nearest_code():
    torch.manual_seed(1)
    q = Quantizer(K=40, V=6, restart_interval=25)
    q.codebook.data = torch.randn(40, 6)
    z = torch.randn(500, 6)
    brute = torch.cdist(z, q.codebook.data).argmin(1)
    assert torch.equal(q.nearest(z), brute)
    zq, idx, l_cb, l_commit = q(z)
    assert torch.equal(idx, brute)
    assert torch.allclose(zq, q.codebook.data[brute], atol=1e-6)  # straight-through value = the code
    assert float(l_cb.detach()) == pytest.approx(float(((q.codebook.data[brute] - z) ** 2).mean()), rel=1e-5)


def test_restart_revives_dead_codes_and_doubles_interval():
    torch.manual_seed(2)
    q = Quantizer(K=16, V=4, restart_interval=3)
    q.codebook.data = torch.randn(16, 4)
    q.codebook.data[8:] += 100.0  # codes 8..15 are far away: never used
    g = torch.Generator().manual_seed(0)
    z = torch.randn(64, 4)
    restarted = []
    for _ in range(3):
        q(z)
        restarted.append(q.step_restart(z, generator=g))
    assert restarted == [0, 0, 8]
    assert int(q.interval) == 6 and int(q.n_restarts) == 1
    assert float(q.codebook.data[8:].abs().max()) < 10  # moved next to the data
    # the revived codes now win some inputs
    idx = q.nearest(torch.cat([z, torch.randn(2000, 4)]))
    assert len(set(idx.tolist()) & set(range(8, 16))) > 0
    # nothing dead at the next check (interval 6): no restart, interval stays
    q.usage.fill_(1.0)
    q.since_check.fill_(5)
    assert q.step_restart(z, generator=g) == 0 and int(q.interval) == 6


def _overfit(m: PVQVAE, tsdf: torch.Tensor, steps: int, seed: int = 0):
    torch.manual_seed(seed)
    x = m.normalise(tsdf[None])
    opt = torch.optim.Adam(m.parameters(), 2e-3)
    g = torch.Generator().manual_seed(seed)
    losses = []
    for _ in range(steps):
        pts, gt = sample_queries(x, m.cfg.n_query, m.cfg.near_frac, generator=g)
        loss, logs, flat = m.loss(x, pts, gt)
        opt.zero_grad()
        loss.backward()
        opt.step()
        m.quantizer.step_restart(flat.detach(), generator=g)
        losses.append(logs["l1"])
    return losses


@pytest.fixture(scope="module")
def overfit_model():
    m = PVQVAE("tiny")
    tsdf = sphere_tsdf(m.cfg.res)
    losses = _overfit(m, tsdf, 150)
    return m.eval(), tsdf, losses


def test_tiny_overfit_reduces_loss(overfit_model):
    m, tsdf, losses = overfit_model
    first, last = np.mean(losses[:5]), np.mean(losses[-10:])
    assert last < 0.15 * first, (first, last)
    idx = m.encode_indices(tsdf[None])
    out = m.decode_grid(m.codes_from_indices(idx)[0], mode="dense")
    # the decoded grid has the sphere's inside/outside right almost everywhere
    agree = float(((out < 0) == (tsdf < 0)).float().mean())
    assert agree > 0.97, agree


def test_near_surface_decode_matches_dense(overfit_model):
    m, tsdf, _ = overfit_model
    codes = m.codes_from_indices(m.encode_indices(tsdf[None]))[0]
    for res in (32, 64):
        st_d, st_n = {}, {}
        dense = m.decode_grid(codes, res, mode="dense", stats=st_d)
        near = m.decode_grid(codes, res, mode="near", stats=st_n)
        band = dense.abs() < 0.3 * m.cfg.trunc
        assert band.any()
        assert torch.allclose(near[band], dense[band], atol=1e-5)
        assert float((near.sign() == dense.sign()).float().mean()) > 0.995
    assert st_n["points"] < st_d["points"]  # at 64³ it evaluates fewer points than the dense grid


def test_empty_code_canonicalisation_is_exact(overfit_model):
    m, tsdf, _ = overfit_model
    m = PVQVAE.from_tensors(dict(m.cfg.__dict__), dict(m.state_dict()))  # a copy
    R = m.cfg.res
    before = m.decode_grid(m.codes_from_indices(m.encode_indices(tsdf[None]))[0], mode="dense")
    old = m.canonicalise_empty_code()
    assert m.empty_code() == 0
    empty = torch.full((1, R, R, R), m.cfg.trunc)
    assert int(m.encode_indices(empty).max()) == 0  # every all-+trunc patch → index 0
    after = m.decode_grid(m.codes_from_indices(m.encode_indices(tsdf[None]))[0], mode="dense")
    assert torch.allclose(before, after, atol=1e-6)
    assert old >= 0


def test_checkpoint_round_trip_and_errors(tmp_path, overfit_model):
    m, tsdf, _ = overfit_model
    path = tmp_path / "ae.safetensors"
    m.save(path, info={"part": "hand", "step": 150})
    meta = read_header(path)
    assert meta["kind"] == "pvqvae" and meta["info"]["part"] == "hand"
    assert json.loads(json.dumps(meta))["config"]["res"] == m.cfg.res
    m2, meta2 = PVQVAE.load(path)
    idx1, idx2 = m.encode_indices(tsdf[None]), m2.encode_indices(tsdf[None])
    assert torch.equal(idx1, idx2)
    pts = voxel_centres_n(m.cfg.res)[None, ::37]
    with torch.no_grad():
        assert torch.allclose(m.decode_points(m.codes_from_indices(idx1), pts),
                              m2.decode_points(m2.codes_from_indices(idx2), pts))
    assert not list(tmp_path.glob(".*.tmp"))  # atomic write left no temp file
    with pytest.raises(InputError, match="'pvqvae' checkpoint, expected 'svho'"):
        load_checkpoint(path, kind="svho")
    bad = tmp_path / "bad.safetensors"
    bad.write_bytes(b"not a safetensors file at all")
    with pytest.raises(InputError, match="not a readable safetensors"):
        PVQVAE.load(bad)
    with pytest.raises(InputError, match="no such file"):
        PVQVAE.load(tmp_path / "missing.safetensors")
    from safetensors.torch import save_file
    plain = tmp_path / "plain.safetensors"
    save_file({"w": torch.zeros(2)}, str(plain))
    with pytest.raises(InputError, match="without HOI metadata"):
        PVQVAE.load(plain)


def test_box_and_sphere_get_different_codes():
    torch.manual_seed(3)
    m = PVQVAE("tiny").eval()
    zs, zb = m.encode(m.normalise(sphere_tsdf(32)[None])), m.encode(m.normalise(box_tsdf(32)[None]))
    assert not torch.allclose(zs, zb)
    assert set(PVQVAE_PRESETS) >= {"paper", "cpu"}
