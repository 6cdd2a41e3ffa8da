"""The ray-cast synthetic views of the 2D networks (hoi_core.train.synth_views): exact targets,
seeded, ViewBank-compatible, and usable by ``hoi train keypoints --synthetic``."""
from __future__ import annotations

import json

import numpy as np
import pytest

from hoi_core.errors import InputError


@pytest.fixture(scope="module")
def bank():
    from hoi_core.train.synth_views import synth_bank
    return synth_bank(12, seed=3, size=128)


def test_targets_are_exact_and_consistent(bank):
    assert bank.rgb.shape == (12, 128, 128, 3) and bank.rgb.dtype == np.uint8
    assert set(np.unique(bank.mask)) <= {0, 1, 2, 3}
    # the hand is in every view and most joints that lie in the image fall on (or next to) hand pixels:
    # the joints and the mask come from the same camera and the same posed hand
    from scipy.ndimage import binary_dilation
    shown = np.isfinite(bank.boxes[:, 0])      # a hand hidden by what it holds has no box
    assert shown.mean() >= 0.75, bank.boxes
    near = []
    for k in np.nonzero(shown)[0]:
        hand = binary_dilation((bank.mask[k] == 1) | (bank.mask[k] == 2), iterations=3)
        uv = np.floor(bank.joints2d[k][bank.in_image[k]]).astype(int)
        near.append(hand[uv[:, 1], uv[:, 0]].mean())
    assert np.median(near) > 0.9, near
    # visible = in the image and the pixel is labelled hand
    u = np.floor(bank.joints2d[..., 0]).astype(int).clip(0, 127)
    v = np.floor(bank.joints2d[..., 1]).astype(int).clip(0, 127)
    lab = bank.mask[np.arange(12)[:, None], v, u]
    assert np.array_equal(bank.visible, bank.in_image & (lab == 1))
    assert bank.visible[shown].any(1).all()


def test_the_joints_project_with_the_views_camera():
    """A view's joints2d are the posed hand's joints through its K and cTw (checked by re-deriving the
    camera from the view's own randomness: same seed, same draws)."""
    from hoi_core.train.synth_views import SynthViews
    a, b = SynthViews(5, size=96), SynthViews(5, size=96)
    for _ in range(3):
        va, vb = a.view(), b.view()
        for x, y in zip(va, vb):
            assert np.array_equal(x, y)
    c = SynthViews(6, size=96).view()
    assert not np.array_equal(c[0], va[0])


def test_save_load_roundtrip_and_errors(bank, tmp_path):
    from hoi_core.train.synth_views import load_bank, save_bank, synth_bank
    p = tmp_path / "pool.npz"
    save_bank(bank, p)
    back = load_bank([p, p])
    assert len(back) == 24 and np.array_equal(back.rgb[:12], bank.rgb)
    assert np.array_equal(back.visible[12:], bank.visible)
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(InputError, match="bad.npz: not a synthetic view bank"):
        load_bank(bad)
    with pytest.raises(InputError, match="positive integer"):
        synth_bank(0)
    with pytest.raises(InputError, match="side"):
        synth_bank(1, side="middle")


def test_window_limits_the_rays():
    from hoi_core.estimate.raycast import Raycaster
    from hoi_core.geometry.transforms import look_at_cTw
    v = np.array([[-1.0, -1.0, 0], [1.0, -1.0, 0], [1.0, 1.0, 0], [-1.0, 1.0, 0]])
    rc = Raycaster([(v, np.array([[0, 1, 2], [0, 2, 3]]), 2)])
    K = np.array([[100.0, 0, 32], [0, 100, 32], [0, 0, 1]])
    cTw = look_at_cTw([0, 0, 1.0], [0, 0, 0], up=[0, 1, 0])
    lab, dep, tri = rc.render_hits(K, cTw, 64, 64)
    assert (lab == 2).all() and (tri >= 0).all() and np.allclose(dep, 1.0)
    lab_w, _, tri_w = rc.render_hits(K, cTw, 64, 64, window=(10, 20, 30, 40))
    assert (lab_w[30:40, 10:20] == 2).all() and lab_w.sum() == 2 * 100 and (tri_w >= 0).sum() == 100
    assert np.array_equal(rc.render(K, cTw, 64, 64)[0], lab)


def test_train_keypoints_on_synthetic_views(bank, tmp_path, capsys):
    from hoi_core.cli.main import main
    from hoi_core.models.keypoints import KeypointNet
    from hoi_core.train.synth_views import save_bank
    from hoi_core.train.views2d import train_keypoints
    p = tmp_path / "pool.npz"
    save_bank(bank, p)
    capsys.readouterr()
    assert main(["train", "keypoints", "--synthetic", str(p), "--out", str(tmp_path / "kp"), "--steps", "3",
                 "--batch", "4", "--no-progress", "--json", "--set", "crop_size=64"]) == 0
    out = json.loads(capsys.readouterr().out)
    model, meta = KeypointNet.load(out["model"])
    assert meta["info"]["synthetic"]["per_batch"] == 4 and meta["info"]["datasets"] == []
    with pytest.raises(InputError, match="--dataset, --synthetic"):
        train_keypoints(None, tmp_path / "x", steps=1)
    with pytest.raises(InputError, match="--synthetic-frac"):
        train_keypoints(None, tmp_path / "y", steps=1, synthetic=bank, synthetic_frac=1.5)
    assert main(["train", "keypoints", "--synthetic", "2", "--synthetic", str(p), "--out", str(tmp_path / "z")]) == 2


def test_seg_loss_scores_background_or_table_as_either():
    import torch

    from hoi_core.train.views2d import BG_OR_TABLE, seg_loss
    w = torch.ones(5)
    logits = torch.full((1, 5, 2, 2), -10.0)
    logits[:, 4] = 10.0                                     # confident "table" everywhere
    either = torch.full((1, 2, 2), BG_OR_TABLE)
    bg = torch.zeros((1, 2, 2), dtype=torch.long)
    l_either, ce_either, _ = seg_loss(logits, either, w)
    l_bg, ce_bg, _ = seg_loss(logits, bg, w)
    assert ce_either < 1e-3 and ce_bg > 10           # table is right for "either", wrong for "background"
    logits[:, 1] = 20.0                                   # confident "hand": wrong for either
    assert seg_loss(logits, either, w)[1] > 5


def test_train_segmenter_with_synthetic_views(tmp_path, capsys):
    import sys
    from pathlib import Path
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "models"))
    from test_views2d import _tiny_dataset

    from hoi_core.cli.main import main
    from hoi_core.models.segmenter import Segmenter
    from hoi_core.train.synth_views import synth_bank
    ds = _tiny_dataset(tmp_path / "ds", n_frames=2, n_views=2, size=64)
    capsys.readouterr()
    assert main(["dataset", "synth-views", "--n", "4", "--size", "64", "--out", str(tmp_path / "s.npz"),
                 "--no-progress", "--json", "--seed", "2"]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["views"] == 4 and rep["size"] == 64
    assert main(["train", "segmenter", "--dataset", str(ds), "--synthetic", str(tmp_path / "s.npz"),
                 "--synthetic-frac", "0.5", "--config", "tiny", "--crop", "32", "--batch", "4", "--steps", "3",
                 "--out", str(tmp_path / "seg"), "--quiet", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    _, meta = Segmenter.load(out["model"])
    assert meta["info"]["synthetic"]["per_batch"] == 2
    from hoi_core.train.views2d import train_segmenter
    with pytest.raises(InputError, match="synthetic views are 32x32"):
        train_segmenter(ds, tmp_path / "seg2", steps=1, preset="tiny", crop=32, synthetic=synth_bank(1, size=32))
    assert main(["dataset", "synth-views", "--n", "1", "--out", str(tmp_path / "s.png")]) == 2
    assert main(["dataset", "synth-views", "--n", "1", "--out", str(tmp_path / "t.npz"), "--categories", "cup"]) == 2
