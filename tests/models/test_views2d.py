"""The 2D networks of the image-only route: segmenter, keypoint net, crops, their trainers (tiny presets)."""
from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from hoi_core.errors import InputError


def test_crop_maps_are_exact_inverses():
    from hoi_core.models.keypoints import crop_images, from_crop, to_crop
    H, W = 60, 80
    img = torch.zeros(1, 1, H, W)
    img[0, 0, 23, 41] = 1.0                        # pixel (u=41, v=23): centre (41.5, 23.5)
    box = np.array([[45.0, 25.0, 20.0]])           # cx, cy, side
    crop = crop_images(img, torch.tensor(box, dtype=torch.float32), 40)   # 2 crop px per image px
    uv = to_crop(np.array([[[41.5, 23.5]]]), box, 40)
    ys, xs = np.nonzero(crop[0, 0].numpy() > 0.2)
    assert abs(xs.mean() + 0.5 - uv[0, 0, 0]) < 0.6 and abs(ys.mean() + 0.5 - uv[0, 0, 1]) < 0.6
    back = from_crop(uv, box, 40)
    assert np.allclose(back, [[[41.5, 23.5]]])
    t = torch.tensor(uv)
    assert torch.allclose(from_crop(t, torch.tensor(box), 40), torch.tensor([[[41.5, 23.5]]], dtype=t.dtype))


def test_hand_box_takes_the_largest_blob_and_its_neighbours():
    from hoi_core.models.keypoints import hand_box
    m = np.zeros((100, 100))
    m[40:60, 30:50] = 1          # the hand
    m[40:60, 52:56] = 1          # a finger split off by the object's handle (close)
    m[5:8, 90:93] = 1            # a far false positive
    cx, cy, side = hand_box(m, box_scale=1.5, min_side=10)
    assert (cx, cy) == (43.0, 50.0) and side == pytest.approx(26 * 1.5)
    assert hand_box(np.zeros((50, 50))) is None


def test_segmenter_forward_predict_save_load(tmp_path):
    from hoi_core.models.segmenter import N_CLASSES, Segmenter
    torch.manual_seed(0)
    m = Segmenter("tiny").eval()
    out = m(torch.rand(2, 3, 64, 64))
    assert out.shape == (2, N_CLASSES, 64, 64)
    probs = m.predict([np.zeros((48, 80, 3), np.uint8), np.full((64, 64, 3), 200, np.uint8)])
    assert probs[0].shape == (48, 80, N_CLASSES) and np.allclose(probs[0].sum(-1), 1, atol=1e-5)
    m.save(tmp_path / "seg.safetensors", {"note": "t"})
    m2, meta = Segmenter.load(tmp_path / "seg.safetensors")
    assert meta["kind"] == "segmenter" and meta["info"]["signature"]["classes"][3] == "distractor"
    x = torch.rand(1, 3, 64, 64)
    assert torch.allclose(m(x), m2(x))
    from hoi_core.models.keypoints import KeypointNet
    with pytest.raises(InputError, match="expected 'keypoints'"):
        KeypointNet.load(tmp_path / "seg.safetensors")
    with pytest.raises(InputError, match="image batch"):
        m(torch.rand(3, 64, 64))


def test_keypoint_soft_argmax_and_predict_in_image_pixels():
    from hoi_core.models.keypoints import KeypointNet
    torch.manual_seed(0)
    m = KeypointNet("tiny").eval()
    S = m.cfg.crop_size
    out = m(torch.rand(2, 3, S, S))
    assert out["uv"].shape == (2, 21, 2) and out["conf_logit"].shape == (2, 21)
    hm = out["heatmap"]
    assert torch.allclose(hm.sum((-1, -2)), torch.ones(2, 21), atol=1e-5)
    assert (out["uv"] >= 0).all() and (out["uv"] <= S).all()
    # a sharply peaked heatmap: soft-argmax lands on that cell's centre
    with torch.no_grad():
        m.log_beta.fill_(8.0)
        m.heat.weight.zero_()
        m.heat.bias.zero_()
    o = m(torch.rand(1, 3, S, S))
    assert torch.allclose(o["uv"], torch.full_like(o["uv"], S / 2), atol=1e-3)  # uniform map → centre
    uv, conf = m.predict(np.zeros((100, 120, 3), np.uint8), (60.0, 50.0, 40.0))
    assert uv.shape == (21, 2) and np.allclose(uv, [60.0, 50.0], atol=1e-2) and ((conf > 0) & (conf < 1)).all()


def _tiny_dataset(root, n_frames=3, n_views=3, size=64, seed=0):
    """A dataset in the documented layout with disc-shaped hand/object/distractor masks and joints2d
    inside the hand disc (trainer mechanics only)."""
    from PIL import Image
    rng = np.random.default_rng(seed)
    (root / "frames").mkdir(parents=True)
    (root / "dataset.json").write_text(json.dumps({"format": "hoi-dataset", "version": 1}))
    lines = []
    yy, xx = np.mgrid[:size, :size] + 0.5
    for f in range(n_frames):
        fid = f"{f:06d}"
        fd = root / "frames" / fid
        views = []
        for v in range(n_views):
            vd = fd / "views" / f"{v:02d}"
            vd.mkdir(parents=True)
            c = rng.uniform(20, 44, 2)
            mask = np.where(yy > 0.7 * size, 4, 0).astype(np.uint8)
            mask[(xx - c[0] - 12) ** 2 + (yy - c[1]) ** 2 < 36] = 3
            mask[(xx - c[0]) ** 2 + (yy - c[1]) ** 2 < 100] = 1
            mask[(xx - c[0] + 6) ** 2 + (yy - c[1] + 6) ** 2 < 16] = 2
            pal = np.array([[20, 20, 40], [220, 170, 140], [40, 160, 40], [40, 40, 200], [120, 120, 120]])
            rgb = np.clip(pal[mask] + rng.normal(0, 8, (size, size, 3)), 0, 255).astype(np.uint8)
            Image.fromarray(rgb).save(vd / "rgb.png")
            Image.fromarray(mask).save(vd / "mask.png")
            j = c + rng.uniform(-6, 6, (21, 2))
            views.append({"name": f"cam{v}", "joints2d": j.tolist(), "joints_in_image": [True] * 21})
            (vd / "camera.json").write_text(json.dumps({"K": [[60, 0, size / 2], [0, 60, size / 2], [0, 0, 1]],
                                                        "cTw": np.eye(4).tolist(), "width": size, "height": size}))
        (fd / "annotations.json").write_text(json.dumps({"views": views}))
        lines.append(json.dumps({"id": fid, "split": "train"}))
    (root / "index.jsonl").write_text("\n".join(lines) + "\n")
    return root


def _hoi_json(capsys, *argv) -> dict:
    """``hoi ARGV`` (with --json): exit 0 and one JSON object on stdout."""
    from hoi_core.cli.main import main
    capsys.readouterr()
    assert main([str(a) for a in argv]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 1, out
    return json.loads(out[0])


def test_trainers_learn_resume_exactly_and_evaluate(tmp_path, capsys):
    from hoi_core.train.views2d import train_segmenter
    torch.set_num_threads(1)
    ds = _tiny_dataset(tmp_path / "ds")
    common = dict(preset="tiny", batch=4, lr=3e-3, seed=0, split="train", log_every=5, quiet=True)
    # the same runs through the CLI, with the --json summary (issue 17): run folder, model, steps, last losses
    cli = ["--dataset", ds, "--config", "tiny", "--batch", 4, "--lr", 3e-3, "--seed", 0, "--split", "train",
           "--log-every", 5, "--quiet", "--steps", 40, "--json"]
    r = _hoi_json(capsys, "train", "segmenter", *cli, "--out", tmp_path / "seg", "--crop", 64, "--ckpt-every", 20)
    log = [json.loads(x) for x in (tmp_path / "seg" / "log.jsonl").read_text().splitlines()]
    assert log[-1]["loss"] < log[0]["loss"]
    assert r == {"out": str(tmp_path / "seg"), "model": str(tmp_path / "seg" / "model.safetensors"), "steps": 40,
                 "last_log": log[-1]}
    # resume: interrupted after 13 steps, resumed to 40 == 40 straight (same weights)
    train_segmenter(ds, tmp_path / "seg_a", steps=40, crop=64, ckpt_every=20, stop_after=13, **common)
    train_segmenter(ds, tmp_path / "seg_a", steps=40, crop=64, ckpt_every=20, resume=True,
                    **{k: v for k, v in common.items()})
    from safetensors.torch import load_file
    a, b = load_file(str(tmp_path / "seg" / "model.safetensors")), load_file(str(tmp_path / "seg_a" / "model.safetensors"))
    assert a.keys() == b.keys() and all(torch.allclose(a[k], b[k], atol=1e-6) for k in a)
    k = _hoi_json(capsys, "train", "keypoints", *cli, "--out", tmp_path / "kp", "--ckpt-every", 40)
    klog = [json.loads(x) for x in (tmp_path / "kp" / "log.jsonl").read_text().splitlines()]
    assert klog[-1]["loss"] < klog[0]["loss"]
    assert k["steps"] == 40 and k["last_log"]["step"] == 40 and k["last_log"]["loss"] == klog[-1]["loss"]
    res = _hoi_json(capsys, "eval", "views2d", "--dataset", ds, "--segmenter", r["model"], "--keypoints", k["model"],
                    "--split", "train", "--json")
    assert res["out"] is None and res["file"] is None and isinstance(res["kp_visible_px"]["n"], int)
    assert res["views"] == 9 and set(res["iou"]) == {"background", "hand", "object", "distractor", "table"}
    assert 0.0 <= res["iou"]["table"] <= 1.0


def test_trainer_errors(tmp_path):
    from hoi_core.train.views2d import train_keypoints, train_segmenter
    ds = _tiny_dataset(tmp_path / "ds", n_frames=1, n_views=1)
    with pytest.raises(InputError, match="--steps"):
        train_segmenter(ds, tmp_path / "a", steps=0)
    with pytest.raises(InputError, match="--lr"):
        train_keypoints(ds, tmp_path / "b", lr=float("nan"))
    with pytest.raises(InputError, match="no frames in split 'val'"):
        train_keypoints(ds, tmp_path / "c", split="val")
    with pytest.raises(InputError, match="--crop"):
        train_segmenter(ds, tmp_path / "d", steps=1, crop=50, preset="tiny")


def test_rotation_augmentation_moves_keypoints_with_the_pixels():
    import torch

    from hoi_core.train import views2d

    S = 64
    uv = np.array([[[10.5, 20.5], [40.5, 12.5], [32.5, 45.5]]] * 6)      # (B, J, 2) crop pixels: pixel centres
    crops = torch.zeros(6, 3, S, S)
    for b in range(6):
        for k, (u, v) in enumerate(uv[b]):
            crops[b, k, int(v), int(u)] = 1.0          # one lit pixel per joint, centred on it
    gen = torch.Generator().manual_seed(3)
    out, uv2 = views2d._rotate_crops(crops, uv, gen)
    assert not np.allclose(uv2, uv)          # some crops were rotated
    for b in range(6):
        for k in range(3):
            ch = out[b, k].numpy()
            ys, xs = np.nonzero(ch > 0.05)
            w = ch[ys, xs]
            centre = np.array([(xs * w).sum() / w.sum() + 0.5, (ys * w).sum() / w.sum() + 0.5])
            assert np.abs(centre - uv2[b, k]).max() < 0.35, (b, k, centre, uv2[b, k])


def test_recentred_crop_follows_the_predicted_joints():
    from hoi_core.models.keypoints import KeypointNet, joints_box
    uv = np.array([[10.0, 20.0], [30.0, 25.0], [20.0, 60.0]])
    cx, cy, side = joints_box(uv, box_scale=1.5, min_side=10)
    assert (cx, cy, side) == (20.0, 40.0, 60.0)
    assert joints_box(np.zeros((21, 2)), 1.6, 24.0) == (0.0, 0.0, 24.0)
    torch.manual_seed(0)
    m = KeypointNet("tiny").eval()
    rng = np.random.default_rng(0)
    ims = [rng.integers(0, 255, (80, 96, 3), dtype=np.uint8) for _ in range(2)]
    boxes = [(40.0, 40.0, 50.0), (50.0, 30.0, 40.0)]
    u0, c0 = m.predict_many(ims, boxes)
    r0 = m.predict_recentred(ims, boxes, rounds=0)
    assert np.array_equal(u0, r0[0]) and np.array_equal(c0, r0[1])
    u1, _ = m.predict_recentred(ims, boxes, rounds=1)
    again, _ = m.predict_many(ims, [joints_box(u, m.cfg.box_scale, m.cfg.min_box_px) for u in u0])
    assert np.allclose(u1, again)


def test_hand_boxes_gives_each_blob_a_candidate_and_the_confidence_picks_one():
    from hoi_core.models.keypoints import KeypointNet, hand_box, hand_boxes
    m = np.zeros((100, 120))
    m[10:40, 10:40] = 1          # a large skin-coloured distractor
    m[60:80, 70:90] = 1          # the hand
    m[2:4, 110:112] = 1          # speckle: below min_ratio × the largest blob
    c = hand_boxes(m, box_scale=1.5, min_side=10)
    assert c == [(25.0, 25.0, 45.0), (80.0, 70.0, 30.0)]
    assert hand_box(m, box_scale=1.5, min_side=10) == c[0]
    assert hand_boxes(np.zeros((20, 20))) == []
    torch.manual_seed(0)
    net = KeypointNet("tiny").eval()
    rng = np.random.default_rng(1)
    ims = [rng.integers(0, 255, (100, 120, 3), dtype=np.uint8), np.zeros((100, 120, 3), np.uint8)]
    uv, conf, chosen = net.predict_located(ims, [c, []])
    per = [net.predict_recentred([ims[0]], [b]) for b in c]
    k = int(np.argmax([p[1].mean() for p in per]))
    assert chosen[0] == c[k] and np.allclose(uv[0], per[k][0][0]) and np.allclose(conf[0], per[k][1][0])
    assert chosen[1] is None and np.isnan(uv[1]).all() and (conf[1] == 0).all()


def test_negative_keypoint_crops_have_no_joints_inside(tmp_path):
    import torch

    from hoi_core.models.configs import keypoint_config
    from hoi_core.train import views2d
    ds = _tiny_dataset(tmp_path / "ds", n_frames=2, n_views=2, size=64)
    bank = views2d.ViewBank(views2d._frames(ds, "train"))
    cfg = keypoint_config("tiny")
    gen = torch.Generator().manual_seed(0)
    idx = np.zeros(400, int)
    crops, uv, in_crop, vis, boxes = views2d._kp_batch(bank, idx, cfg, gen, True, "cpu")
    b = bank.boxes[0]
    far = np.hypot(boxes[:, 0] - 0.5 * (b[0] + b[2]), boxes[:, 1] - 0.5 * (b[1] + b[3])) > 0.9 * boxes[:, 2]
    frac = far.mean()
    assert 0.04 < frac < 0.2, frac                  # KP_NEGATIVE_FRAC = 0.1 of the crops moved off the hand
    assert not vis[torch.from_numpy(far)].any()     # no joint of the hand disc is visible in them
