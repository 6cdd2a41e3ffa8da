"""SVHO classifier: shapes, the weighted cross-entropy, projection and crops, fusion, checkpoints."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from hoi_core.errors import InputError
from hoi_core.models.checkpoint import load_checkpoint
from hoi_core.models.pvqvae import PVQVAE
from hoi_core.models.svho import SVHO, cell_points_h, crop_to_grid, fuse, project, remap_mask


def tiny_model():
    torch.manual_seed(0)
    return SVHO("tiny", PVQVAE("tiny"), PVQVAE("tiny"))


def camera(S=64, dist=0.6):
    K = torch.tensor([[S * 1.2, 0, S / 2], [0, S * 1.2, S / 2], [0, 0, 1.0]])
    cTh = torch.eye(4)
    cTh[:3, 3] = torch.tensor([-0.06, 0.0, dist + 0.03])  # grid centre (0.06, 0, -0.03) on the optical axis
    return K, cTh


def test_forward_shapes_and_loss_weights():
    m = tiny_model()
    S, n, B = m.cfg.image_size, m.cfg.n_cells, 2
    K, cTh = camera(S)
    out = m(torch.rand(B, 3, S, S), K.expand(B, 3, 3), cTh.expand(B, 4, 4))
    assert out["hand"].shape == (B, m.cfg.K_hand, n, n, n)
    assert out["object"].shape == (B, m.cfg.K_object, n, n, n)
    assert out["mask_logits"].shape == (B, 3, S, S) and out["mask_cells"].shape == (B, 3, n, n, n)
    w = m.class_weights(m.cfg.K_hand)
    assert w[0] == pytest.approx(0.25) and torch.all(w[1:] == 0.75)
    # the weighted CE equals the hand-computed weighted mean
    zh = torch.randint(0, m.cfg.K_hand, (B, n, n, n))
    zh[0, :4] = 0
    zo = torch.randint(0, m.cfg.K_object, (B, n, n, n))
    loss, logs = m.loss(out, zh, zo, None)
    lp = out["hand"].detach().log_softmax(1).gather(1, zh[:, None])[:, 0]
    wt = w[zh]
    assert logs["ce_hand"] == pytest.approx(float(-(wt * lp).sum() / wt.sum()), rel=1e-4)
    with pytest.raises(InputError, match="expects 64×64"):
        m(torch.rand(1, 3, 32, 32), K[None], cTh[None])
    # the autoencoders are frozen and not among the trainable parameters
    names = {id(p) for p in m.trainable_parameters()}
    assert all(id(p) not in names for p in m.ae_hand.parameters())


def test_projection_matches_pinhole_and_grid_centre():
    K, cTh = camera(64)
    pts = cell_points_h(8, 1, (0.06, 0.0, -0.03), 0.32)
    assert pts.shape == (512, 3)
    assert torch.allclose(pts.mean(0), torch.tensor([0.06, 0.0, -0.03]), atol=1e-6)
    uv, z = project(torch.tensor([[0.06, 0.0, -0.03], [0.16, 0.05, -0.03]]), cTh[None], K[None])
    assert torch.allclose(uv[0, 0], torch.tensor([32.0, 32.0]), atol=1e-4)  # centre → principal point
    assert torch.allclose(uv[0, 1], torch.tensor([32 + 76.8 * 0.1 / 0.6, 32 + 76.8 * 0.05 / 0.6]), atol=1e-3)
    assert z[0, 0] == pytest.approx(0.6)


def test_crop_to_grid_keeps_projection_consistent():
    H, W = 120, 160
    K = np.array([[150.0, 0, 70], [0, 150.0, 65], [0, 0, 1]])
    cTh = np.eye(4)
    cTh[:3, 3] = [-0.02, 0.01, 0.7]
    img = np.zeros((H, W, 3), np.uint8)
    img[:, :, 0] = np.arange(W)[None, :] * 255 // W  # red encodes the column
    mask = np.zeros((H, W), np.uint8)
    mask[60:70, 80:90] = 2
    mask[0:5, 0:5] = 3  # distractor → background
    crop, Kc, mc = crop_to_grid(img, K, cTh, 64, mask=mask)
    assert crop.shape == (3, 64, 64) and mc.shape == (64, 64) and set(np.unique(mc)) <= {0, 2}
    p = np.array([0.1, 0.02, -0.05])
    pc = cTh[:3, :3] @ p + cTh[:3, 3]
    uv = (K @ pc)[:2] / pc[2]
    uvc = (Kc @ pc)[:2] / pc[2]
    # the crop pixel at uvc shows the image pixel at uv (red channel encodes the column)
    col = crop[0, int(uvc[1]), int(uvc[0])] * 255
    assert abs(col - int(uv[0]) * 255 // W) < 255 / W * 3
    # the grid's corners all land inside the crop
    c = np.array([[sx, sy, sz] for sx in (-.16, .16) for sy in (-.16, .16) for sz in (-.16, .16)]) + [0.06, 0, -0.03]
    pcs = c @ cTh[:3, :3].T + cTh[:3, 3]
    uvs = pcs @ Kc.T
    uvs = uvs[:, :2] / uvs[:, 2:]
    assert uvs.min() >= 0 and uvs.max() <= 64
    behind = cTh.copy()
    behind[2, 3] = -0.5
    with pytest.raises(InputError, match="behind the camera"):
        crop_to_grid(img, K, behind, 64)
    with pytest.raises(InputError, match="H×W×3"):
        crop_to_grid(img[..., 0], K, cTh, 64)
    assert remap_mask(np.array([0, 1, 2, 3, 4])).tolist() == [0, 1, 2, 0, 0]


def test_fusions():
    torch.manual_seed(0)
    K, n = 5, 2
    sharp = torch.full((K, n, n, n), 0.01)
    sharp[3] = 1 - 0.04
    flat = torch.full((K, n, n, n), 1.0 / K)
    wrong = torch.full((K, n, n, n), 0.1)
    wrong[1] = 0.6
    probs = torch.stack([sharp, flat, wrong])
    assert torch.allclose(fuse(probs, "mean"), probs.mean(0))  # Eq. 3
    conf = fuse(probs, "confidence")
    assert torch.allclose(conf.sum(0), torch.ones(n, n, n))
    # the flat (maximum-entropy) view gets no weight; the sharp view dominates the less sure one
    assert int(conf.argmax(0).flatten()[0]) == 3
    mask = torch.stack([torch.zeros(n, n, n), torch.zeros(n, n, n), torch.ones(n, n, n)])
    fm = fuse(probs, "mask", mask)
    assert int(fm.argmax(0).flatten()[0]) == 1  # the view that sees the part wins
    assert torch.allclose(fm.sum(0), torch.ones(n, n, n))
    with pytest.raises(InputError, match="--fusion 'max'"):
        fuse(probs, "max")


def test_checkpoint_round_trip_and_wrong_kind(tmp_path):
    m = tiny_model().eval()
    p = tmp_path / "svho.safetensors"
    m.save(p, info={"step": 3})
    m2, meta = SVHO.load(p)
    assert meta["kind"] == "svho" and meta["info"]["step"] == 3
    K, cTh = camera(64)
    x = torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        a, b = m(x, K[None], cTh[None]), m2(x, K[None], cTh[None])
    assert torch.allclose(a["object"], b["object"], atol=1e-6)
    assert torch.equal(m.ae_hand.quantizer.codebook, m2.ae_hand.quantizer.codebook)
    ae = tmp_path / "ae.safetensors"
    m.ae_hand.save(ae)
    with pytest.raises(InputError, match="'pvqvae' checkpoint, expected 'svho'"):
        SVHO.load(ae)
    with pytest.raises(InputError, match="'svho' checkpoint, expected 'pvqvae'"):
        PVQVAE.load(p)
    assert load_checkpoint(p)[0]["info"]["ae_hand"]["res"] == 32
