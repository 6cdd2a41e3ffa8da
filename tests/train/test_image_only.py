"""The image-only reconstruction end to end with the SHIPPED models (CI-sized): render one frame of an
unseen category at 256² with 8 views (the shipped 2D networks' training resolution), strip it to what a
calibrated capture has (views/<vv>/rgb.png + camera.json), run `hoi reconstruct`, and assert a quality
floor against the ground truth; plus the clear errors of bad captures."""
from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from hoi_core.cli.main import main

JOB = """
[job]
name = "image-only-ci"
frames = 1
seed = 424242

[render]
width = 256
height = 256
samples = 16
denoise = false

[scene]
views = 8
rig = "dexycb"
clutter = [1, 1]
side = "right"
held_prob = 1.0
distance = [0.5, 0.8]
hfov_deg = [30, 40]

[objects]
categories = ["box"]
distractors = ["can", "ball"]

[splits]
train = 0.0
val = 0.0
test = 1.0

[grasp]
fast = true
candidates = 1
attempts = 3
"""


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    root = tmp_path_factory.mktemp("image_only")
    job = root / "job.toml"
    job.write_text(JOB)
    assert main(["render", str(job), "--out", str(root / "ds"), "--no-progress"]) == 0
    frame = root / "ds" / "frames" / "000000"
    capture = root / "capture"
    for v in sorted((frame / "views").iterdir()):
        d = capture / "views" / v.name
        d.mkdir(parents=True)
        shutil.copy(v / "rgb.png", d / "rgb.png")
        shutil.copy(v / "camera.json", d / "camera.json")
    return {"frame": frame, "capture": capture, "root": root}


@pytest.mark.slow
def test_reconstruct_from_images_alone_meets_a_quality_floor(rendered, tmp_path):
    from hoi_core.eval.metrics import evaluate_pair
    from hoi_core.infer.evaluation import gt_meshes_h
    from hoi_core.result import read_result

    out = tmp_path / "res"
    assert main(["reconstruct", str(rendered["capture"]), "--out", str(out)]) == 0
    res = read_result(out)
    assert res.source["method"].startswith("image-only") and res.source["wrist"] == "estimate"
    assert res.hand is not None and res.object is not None and res.joints_w is not None
    assert set(res.hand_params) >= {"global_orient", "hand_pose", "betas", "transl"}
    ann = json.loads((rendered["frame"] / "annotations.json").read_text())
    mpjpe = np.linalg.norm(res.joints_w - np.asarray(ann["hand"]["joints3d_world"]), axis=-1).mean() * 1000
    gt = gt_meshes_h(rendered["frame"])
    m = evaluate_pair((res.hand.vertices, res.hand.faces), gt["hand"], (res.object.vertices, res.object.faces),
                      gt["object"], align="hand-frame", n=10000, seed=0)
    # Floors set from this frame's measured values with the shipped CPU 2D networks (round 4,
    # docs/estimate.md) — MPJPE 32 mm, hand F@5mm 0.14, object F@10mm 0.33, joint centre 3 mm off (round 2
    # gave 101 mm, 0.12, 0.23) — with about 2x margin: they catch a broken chain (a wrong camera convention
    # or hand frame puts the hand metres away and scores 0) and a return to the round-2 hand, not a small
    # regression. Raise them when better 2D networks ship.
    assert mpjpe < 65.0, mpjpe
    assert m["hand"]["fscore"]["5mm"] > 0.06, m["hand"]
    assert m["object"]["fscore"]["10mm"] > 0.15, m["object"]
    centre = np.linalg.norm(res.joints_w.mean(0) - np.asarray(ann["hand"]["joints3d_world"]).mean(0))
    assert centre < 0.03, centre
    for k in ("segment_s", "keypoints_s", "triangulate_s", "fit_s", "hand_depth_s", "hull_s", "total_s"):
        assert k in res.timings


@pytest.mark.slow
def test_bad_captures_get_clear_errors(rendered, tmp_path, capsys):
    cap = rendered["capture"]

    def err(frame, *extra):
        capsys.readouterr()
        rc = main(["reconstruct", str(frame), "--out", str(tmp_path / "o"), *extra])
        assert rc == 2
        return capsys.readouterr().err

    empty = tmp_path / "empty"
    (empty / "views").mkdir(parents=True)
    assert "has no views" in err(empty)
    assert "no views/ folder" in err(tmp_path)
    broken = tmp_path / "broken"
    shutil.copytree(cap, broken)
    (broken / "views" / "03" / "rgb.png").write_bytes(b"not a png")
    assert "views/03/rgb.png: corrupt or unreadable" in err(broken)
    skew = tmp_path / "skew"
    shutil.copytree(cap, skew)
    c = json.loads((skew / "views" / "02" / "camera.json").read_text())
    c["cTw"][0][0] *= 1.5
    (skew / "views" / "02" / "camera.json").write_text(json.dumps(c))
    assert "cTw is not a rigid transform" in err(skew)
    dup = tmp_path / "dup"
    shutil.copytree(cap, dup)
    shutil.copy(dup / "views" / "00" / "camera.json", dup / "views" / "05" / "camera.json")
    assert "have the same camera" in err(dup)
    dark = tmp_path / "dark"
    shutil.copytree(cap, dark)
    from PIL import Image
    for v in (dark / "views").iterdir():
        Image.fromarray(np.zeros((256, 256, 3), np.uint8)).save(v / "rgb.png")
    assert "no hand found" in err(dark)
    assert not (tmp_path / "o").exists()   # nothing half-written


@pytest.mark.slow
def test_eval_multiview_oracle_2d_reaches_the_geometric_bound(rendered, tmp_path, capsys):
    """With the annotations in place of the 2D networks (rendered masks, joints2d + 1 px noise) the
    geometric stages (triangulation, fit, hull) must be near-exact: the chain's frames are right."""
    import csv

    ds = rendered["root"] / "ds"
    out = tmp_path / "ev"
    assert main(["eval", "multiview", "--dataset", str(ds), "--split", "all", "--method", "image-only,svho",
                 "--oracle-2d", "1.0", "--view-counts", "2,8", "--repeats", "1", "--samples", "2000",
                 "--out", str(out), "--json"]) == 0
    printed = capsys.readouterr().out.splitlines()        # --json: one object (the tables went to stderr)
    assert len(printed) == 1 and "NaN" not in printed[0]
    doc = json.loads(printed[0])
    assert doc["files"] == [str(out / f"multiview_estimate.{s}") for s in ("md", "csv", "json")]
    assert len(doc["rows"]) == len(json.loads((out / "multiview_estimate.json").read_text(),
                                              parse_constant=float)["rows"]) and doc["repeats"] == 1
    rows = {(r["method"], r["align"], r["views"]): r for r in csv.DictReader(open(out / "multiview_estimate.csv"))}
    r8 = rows[("image-only (estimate wrist)", "world", "8")]
    assert float(r8["hand_mpjpe_mm_mean"]) < 5.0
    assert float(r8["hand_fscore@5mm_mean"]) > 0.95
    assert float(r8["object_fscore@10mm_mean"]) > 0.5
    assert ("svho (estimate wrist)", "hand-frame", "8") in rows
    assert ("image-only, object: hull (estimate wrist)", "hand-frame", "8") not in rows   # hull is the default row
    assert any(k[0].startswith("image-only, object: resolver") for k in rows)
    md = (out / "multiview_estimate.md").read_text()
    assert "### alignment `world`" in md and "hand_mpjpe_mm" in md
    capsys.readouterr()
    assert main(["eval", "multiview", "--dataset", str(ds), "--split", "all", "--views", "9",
                 "--out", str(tmp_path / "e2")]) == 2
    err = capsys.readouterr().err
    assert "the frames have only 8 views" in err
    assert "--views is deprecated" in err and "use --view-counts" in err   # the old spelling still works


@pytest.mark.slow
def test_reconstruct_with_the_prior(rendered, tmp_path, capsys):
    """`hoi reconstruct --prior`: the object and θ refined by the shipped G-HOP prior (issue 14 item 6);
    the Result says so, its hand is the model posed by the refined θ in the fit's hand frame."""
    from hoi_core.eval.metrics import evaluate_pair
    from hoi_core.infer.evaluation import gt_meshes_h
    from hoi_core.result import read_result

    out = tmp_path / "res"
    assert main(["reconstruct", str(rendered["capture"]), "--prior", "--prior-category", "mug",
                 "--prior-steps", "2", "--out", str(out)]) == 0
    res = read_result(out)
    assert res.source["method"].endswith("+ghop") and res.source["prior"]["category"] == "mug"
    assert res.source["prior"]["steps"] == 2 and "prior_s" in res.timings
    assert res.object is not None and len(res.hand_params["hand_pose"]) == 45
    import torch

    from hoi_core.hand import HandModel
    hand = HandModel.builtin("right")
    with torch.no_grad():
        ho = hand(hand_pose=torch.tensor([res.hand_params["hand_pose"]], dtype=hand.template.dtype),
                  betas=torch.tensor([res.hand_params["betas"]], dtype=hand.template.dtype))
    np.testing.assert_allclose(res.hand.vertices, ho.vertices[0].numpy(), atol=1e-5)
    jw = ho.joints[0].double().numpy() @ res.wTh[:3, :3].T + res.wTh[:3, 3]
    np.testing.assert_allclose(res.joints_w, jw, atol=1e-5)
    gt = gt_meshes_h(rendered["frame"])
    m = evaluate_pair(None, None, (res.object.vertices, res.object.faces), gt["object"], parts=("object",),
                      align="hand-frame", n=10000, seed=0)
    assert m["object"]["fscore"]["10mm"] > 0.05, m["object"]      # the chain holds (floor as above)
    capsys.readouterr()
    for extra, msg in ((["--prior", "--method", "svho", "--wrist", "gt"], "image-only route"),
                       (["--prior-category", "mug"], "need --prior"),
                       (["--prior", "--prior-category", "spaceship"], "spaceship"),
                       (["--prior", str(tmp_path / "none.safetensors")], "no such checkpoint")):
        assert main(["reconstruct", str(rendered["capture"]), "--out", str(tmp_path / "o"), *extra]) == 2
        assert msg in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


@pytest.mark.slow
def test_reconstruct_with_texture_from_images_alone(rendered, tmp_path):
    """`hoi reconstruct --texture`: both parts unwrapped and baked from the capture's own images, the
    segmenter's masks narrowing the views; readable, exportable, and coloured like the capture."""
    from PIL import Image

    from hoi_core.result import read_result
    from hoi_core.texture.export import read_glb

    out = tmp_path / "tex"
    assert main(["reconstruct", str(rendered["capture"]), "--texture", "--texture-size", "256", "--out", str(out)]) == 0
    res = read_result(out)
    for part in ("hand", "object"):
        m = getattr(res, part)
        assert m.uv is not None and m.vmap is not None
        tex = np.asarray(Image.open(getattr(res, f"{part}_texture")).convert("RGB"), float) / 255
        assert tex.shape == (256, 256, 3) and tex.std() > 0.01, part          # not a flat fill
        # measured on this frame: hand 6 % of texels seen (its fit is ~10 cm off with the shipped
        # 2D networks, and the segmenter's masks keep only the pixels where it overlaps the hand)
        assert res.source[f"texture_{part}_seen"] > 0.02, res.source
    assert {"texture_unwrap_s", "texture_bake_s"} <= set(res.timings)
    # the object's texture is the colour of the object in the capture (mean over its pixels, GT mask)
    from hoi_core.data.reader import Frame

    fr = Frame(str(rendered["root"] / "ds"), "000000")
    oid = next(i["id"] for i in fr.instances if i["name"] == "object")
    pix = np.concatenate([v.rgb[v.instance == oid].reshape(-1, 3) for v in fr.views]).astype(float)
    pix = pix / 255 if pix.max() > 1.5 else pix
    obj = np.asarray(Image.open(res.object_texture).convert("RGB"), float).reshape(-1, 3) / 255
    assert np.abs(np.median(obj, 0) - np.median(pix, 0)).max() < 0.15
    assert main(["result", "export", str(out), "--out", str(tmp_path / "s.glb")]) == 0
    assert set(read_glb(tmp_path / "s.glb")) == {"hand", "object"}
