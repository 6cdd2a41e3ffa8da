"""Fine-tuning (``--init``) for both trainers, and evaluation over chosen view counts."""
from __future__ import annotations

import json

import pytest
import torch
from safetensors.torch import load_file

from hoi_core.errors import InputError
from hoi_core.models.checkpoint import read_header


def test_ae_init_from_pvqvae_and_from_svho(trained, fake_dataset, tmp_path):
    from hoi_core.models.svho import SVHO
    from hoi_core.train.ae import train_ae

    # one step at lr 0 keeps the weights: the run starts exactly from the checkpoint's autoencoder
    r = train_ae(fake_dataset, "hand", tmp_path / "a", steps=1, batch=2, lr=0.0, split="all", quiet=True,
                 init=str(trained["ae_hand"]))
    got = load_file(r["checkpoint"])
    want = load_file(str(trained["ae_hand"]))
    assert got.keys() == want.keys()
    from hoi_core.models.pvqvae import PVQVAE
    params = [n for n, _ in PVQVAE.load(trained["ae_hand"])[0].named_parameters()]
    assert params
    for k in params:   # every weight (code-usage counters are buffers and move with any step)
        assert torch.equal(got[k], want[k]), k
    info = read_header(r["checkpoint"])["info"]
    assert info["init"] == str(trained["ae_hand"]) and info["part"] == "hand"

    # from an SVHO checkpoint: its embedded object autoencoder, trainable again (loss goes down)
    r = train_ae(fake_dataset, "object", tmp_path / "b", steps=6, batch=2, lr=3e-3, split="all", quiet=True,
                 init=str(trained["svho"]), log_every=1)
    svho, _ = SVHO.load(trained["svho"])
    got = load_file(r["checkpoint"])
    ref = {k: v for k, v in svho.ae_object.state_tensors().items()}
    assert got.keys() == ref.keys()
    assert any(not torch.equal(got[k], ref[k]) for k in ref if ref[k].is_floating_point())  # it trained
    logs = [json.loads(x) for x in (tmp_path / "b" / "log.jsonl").read_text().splitlines()]
    assert len(logs) == 6 and all(x["l1"] > 0 for x in logs)

    with pytest.raises(InputError, match="autoencoder of the 'hand' part"):
        train_ae(fake_dataset, "object", tmp_path / "c", steps=1, quiet=True, init=str(trained["ae_hand"]))
    with pytest.raises(InputError, match="drop --set"):
        train_ae(fake_dataset, "hand", tmp_path / "d", steps=1, quiet=True, init=str(trained["ae_hand"]),
                 overrides={"K": 8})


def test_svho_init_keeps_the_backbone(trained, fake_dataset, tmp_path):
    from hoi_core.train.svho import train_svho

    r = train_svho(fake_dataset, trained["ae_hand"], trained["ae_object"], tmp_path / "s", steps=1, batch=2,
                   lr=0.0, split="all", quiet=True, init=str(trained["svho"]), crop_jitter=0.1)
    got, want = load_file(r["checkpoint"]), load_file(str(trained["svho"]))
    assert got.keys() == want.keys()
    for k in want:
        # weights (not BatchNorm running statistics, which a training step updates at any lr)
        if not k.startswith(("ae_hand.", "ae_object.")) and "running_" not in k and want[k].is_floating_point():
            assert torch.equal(got[k], want[k]), k
    info = read_header(r["checkpoint"])["info"]
    assert info["init"] == str(trained["svho"]) and info["crop_jitter"] == 0.1
    with pytest.raises(InputError, match="drop --set"):
        train_svho(fake_dataset, trained["ae_hand"], trained["ae_object"], tmp_path / "t", steps=1,
                   quiet=True, init=str(trained["svho"]), overrides={"head_channels": 8})


def test_crop_jitter_keeps_projection_exact():
    """A shifted/scaled crop moves K_crop with it: a 3D point projects onto the same image content."""
    import numpy as np

    from hoi_core.models.svho import crop_to_grid

    H = W = 96
    img = np.zeros((H, W, 3), np.uint8)
    img[40:44, 50:54] = 255                      # a bright square around pixel (51.5, 41.5)
    K = np.array([[100.0, 0, 48], [0, 100.0, 48], [0, 0, 1]])
    cTh = np.eye(4)
    cTh[:3, 3] = [-0.06, 0.0, 0.8]               # grid centre (0.06, 0, -0.03) in front of the camera
    X = np.array([(51.5 + 0.5 - 48) / 100 * 0.77, (41.5 + 0.5 - 48) / 100 * 0.77, 0.77])  # camera coords
    for margin, shift in ((1.05, (0.0, 0.0)), (1.2, (0.08, -0.05)), (0.98, (-0.1, 0.1))):
        crop, Kc, _ = crop_to_grid(img, K, cTh, 64, margin=margin, shift=shift)
        u, v, w = Kc @ X
        px, py = int(u / w), int(v / w)
        assert crop[:, py, px].mean() > 0.5, (margin, shift)


def test_eval_multiview_view_counts(trained, fake_dataset, tmp_path):
    from hoi_core.infer.evaluation import eval_multiview

    s = eval_multiview(fake_dataset, trained["svho"], tmp_path / "e", repeats=2, fusions=("mean",),
                       aligns=("hand-frame",), split="test", n_samples=2000, quiet=True, view_counts=(1, 3))
    assert sorted({r["views"] for r in s["rows"]}) == [1, 3]
    assert (tmp_path / "e" / "multiview.md").is_file()
    with pytest.raises(InputError, match="view counts must be positive"):
        eval_multiview(fake_dataset, trained["svho"], tmp_path / "f", view_counts=(0, 2), quiet=True)
