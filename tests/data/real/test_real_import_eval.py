"""`hoi dataset import` writes each real dataset in our layout; `hoi dataset check` finds only the
documented differences; our readers read it back exactly; `hoi eval multiview --dataset dexycb:PATH`
runs end to end (oracle 2D) with and without the MANO file."""
from __future__ import annotations

import csv
import json
from collections import Counter

import numpy as np
import pytest

from hoi_core.cli.main import main
from hoi_core.data.check import check_dataset
from hoi_core.data.reader import Dataset
from realdata_builders import DEX_K, HO_K

# what a real capture cannot have (docs/real-datasets.md): the only problems the checker may report
DOCUMENTED_MISSING = ("normal.exr", "amodal/hand.png", "amodal/object.png", "amodal/distractor_00.png")


def _problems(out, extra_missing=()):
    probs = check_dataset(out)
    codes = Counter(p.code for p in probs)
    assert set(codes) <= {"missing-file", "depth-mask-mismatch"}, [str(p) for p in probs if p.code not in
                                                                   ("missing-file", "depth-mask-mismatch")][:5]
    missing = {p.message.replace(" is missing", "") for p in probs if p.code == "missing-file"}
    assert missing <= set(DOCUMENTED_MISSING) | set(extra_missing), missing
    return codes, missing


def test_import_dexycb_with_mano(dex, tmp_path, capsys):
    out = tmp_path / "dex_s0_test"
    assert main(["dataset", "import", f"dexycb:{dex.root}?partial=true", "--out", str(out), "--mano", str(dex.mano),
                 "--limit", "3", "--no-progress", "--json"]) == 0
    s = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert s["frames"] == 3 and s["views"] == 24 and s["kind"] == "dexycb" and s["split"] == "test"
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".")]        # no temporary folder left
    codes, missing = _problems(out)
    assert "meshes/hand.ply" not in missing and codes["depth-mask-mismatch"] > 0  # the table has depth, no label
    info = json.loads((out / "dataset.json").read_text())
    assert info["version"] == 2 and info["source"]["kind"] == "dexycb" and info["source"]["setup"] == "s0"
    assert info["source"]["missing_subjects"] and any("normal.exr" in a for a in info["source"]["absent"])
    ds = Dataset(out)
    assert len(ds) == 3 and ds.split("test") == ds.ids
    fr = ds[0]
    sc = dex.scenes["near"]
    assert len(fr.views) == 8
    for i, v in enumerate(fr.views):
        np.testing.assert_allclose(v.K, DEX_K)
        np.testing.assert_allclose(v.cTw, dex.cTw[i], atol=1e-9)
        pc = fr.joints3d_world @ v.cTw[:3, :3].T + v.cTw[:3, 3]
        np.testing.assert_allclose(v.joints2d, (pc @ v.K.T)[:, :2] / pc[:, 2:3], atol=1e-9)
        assert v.mask.shape == (60, 80) and v.depth.dtype == np.float32
        assert set(np.unique(v.mask)) <= {0, 1, 2, 3} and set(np.unique(v.instance)) <= {0, 1, 2, 4}
    assert any((v.instance == 4).any() for v in fr.views)             # the distractor, instance 4 + 0
    np.testing.assert_allclose(fr.wTo, sc.wTo, atol=2e-6)
    hv, hf = fr.hand_mesh()
    np.testing.assert_allclose(hv, sc.hand_v, atol=3e-5)
    ov, _ = fr.object_mesh()
    np.testing.assert_allclose(ov, sc.obj_world(), atol=2e-6)
    np.testing.assert_allclose(fr.joints3d_hand, (fr.joints3d_world - fr.wTh[:3, 3]) @ fr.wTh[:3, :3], atol=1e-9)
    assert fr.annotations["hand"]["model"] == "mano" and len(fr.annotations["hand"]["hand_pose"]) == 45
    # the checker's CLI agrees: only documented problems (exit 1 because they are problems)
    assert main(["dataset", "check", str(out)]) == 1
    printed = capsys.readouterr().out
    assert "camera-inconsistent" not in printed and "instance-mismatch" not in printed


def test_import_without_mano_lacks_only_the_hand_mesh(dex, tmp_path, capsys):
    out = tmp_path / "dex_nomano"
    assert main(["dataset", "import", f"dexycb:{dex.root}", "--partial", "--out", str(out), "--limit", "1",
                 "--no-progress"]) == 0
    text = capsys.readouterr().out
    assert "absent: meshes/hand.ply" in text
    _, missing = _problems(out, extra_missing=("meshes/hand.ply",))
    assert "meshes/hand.ply" in missing
    ann = Dataset(out)[0].annotations
    assert ann["hand"]["mesh"] is None and "--mano" in ann["hand"]["mesh_note"] and ann["hand"]["transl"] is None


def test_import_ho3d_and_obman(ho3d, obman, tmp_path, capsys):
    out = tmp_path / "ho3d_train"
    assert main(["dataset", "import", f"ho3d:{ho3d.root}", "--split", "train", "--out", str(out),
                 "--mano", str(ho3d.mano), "--no-progress"]) == 0
    # MC1 has no seg/ folder: its view has no mask.png / instance.png (documented)
    _problems(out, extra_missing=("mask.png", "instance.png"))
    ds = Dataset(out)
    assert ds.ids == ["ABF10_0000", "ABF10_0001", "MC1_0003"]
    np.testing.assert_allclose(ds[0].views[0].K, HO_K)
    np.testing.assert_allclose(ds[0].joints3d_world, ho3d.scenes["ABF10/0000"].joints, atol=2e-6)
    out2 = tmp_path / "obman_test"
    assert main(["dataset", "import", f"obman:{obman.root}?models={obman.shapenet}", "--out", str(out2),
                 "--no-progress"]) == 0
    codes, _ = _problems(out2, extra_missing=("meshes/hand.ply",))
    assert "depth-mask-mismatch" not in codes            # rendered depth: exactly the hand and the object
    assert Dataset(out2).ids == ["00000000", "00000001"]
    capsys.readouterr()
    assert main(["dataset", "import", f"ho3d:{ho3d.root}", "--split", "evaluation", "--out", str(tmp_path / "e"),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert "no frame of split 'evaluation' was kept (1 × no 21-joint hand annotation (wrist only" in err
    assert not (tmp_path / "e").exists()


def test_import_errors(dex, tmp_path, capsys):
    out = tmp_path / "o"
    out.mkdir()
    (out / "x").write_text("busy")
    assert main(["dataset", "import", f"dexycb:{dex.root}?partial=1", "--out", str(out), "--limit", "1",
                 "--no-progress"]) == 2
    assert "not empty (pass --overwrite" in capsys.readouterr().err
    assert main(["dataset", "import", f"dexycb:{dex.root}?partial=1", "--out", str(out), "--limit", "1",
                 "--overwrite", "--no-progress"]) == 0
    assert not (out / "x").exists() and (out / "index.jsonl").is_file()
    capsys.readouterr()
    assert main(["dataset", "import", f"dexycb:{dex.root}?partial=1", "--select", "alignsdf", "--out",
                 str(tmp_path / "a"), "--no-progress"]) == 2
    assert "pass --mano" in capsys.readouterr().err
    assert main(["dataset", "import", f"coco:{dex.root}", "--out", str(tmp_path / "b")]) == 2
    assert "KIND:PATH" in capsys.readouterr().err
    # a source that fails half-way leaves nothing behind
    assert main(["dataset", "import", f"dexycb:{dex.root}?partial=1", "--split", "train", "--out",
                 str(tmp_path / "t"), "--no-progress"]) == 2
    assert "meta.yml: not found" in capsys.readouterr().err
    assert not (tmp_path / "t").exists() and not [p for p in tmp_path.iterdir() if p.name.startswith(".t")]


def test_resolve_dataset_imports_once(dex, cache_dir, capsys):
    from hoi_core.data.real import resolve_dataset
    spec = f"dexycb:{dex.root}?partial=true"
    a, split = resolve_dataset(spec, "test", limit=1)
    assert split == "test" and a.parent == cache_dir / "real" and (a / "index.jsonl").is_file()
    assert "importing split test" in capsys.readouterr().out
    b, _ = resolve_dataset(spec, "test", limit=1)
    assert a == b and "using the import" in capsys.readouterr().out
    c, _ = resolve_dataset(spec, "test", limit=2, quiet=True)
    assert c != a and len(Dataset(c)) == 2


def _rows(out):
    return {(r["method"], r["align"], r["views"]): r for r in csv.DictReader(open(out / "multiview_estimate.csv"))}


@pytest.mark.slow
def test_eval_multiview_on_dexycb_end_to_end(dex, cache_dir, tmp_path, capsys):
    """The smallest honest end-to-end run: `hoi eval multiview --dataset dexycb:PATH` with the annotations in
    place of the 2D networks (--oracle-2d 1), 8 views, one frame; with the MANO file every metric is there,
    without it the hand-mesh metrics are skipped with a message and MPJPE and the object metrics remain."""
    args = ["eval", "multiview", "--split", "test", "--method", "image-only", "--oracle-2d", "1", "--view-counts", "8",
            "--repeats", "1", "--max-frames", "1", "--samples", "1000", "--no-ablation"]
    spec = f"dexycb:{dex.root}?partial=true&mano={dex.mano}"
    assert main(args + ["--dataset", spec, "--out", str(tmp_path / "ev")]) == 0
    r = _rows(tmp_path / "ev")
    world = r[("image-only (estimate wrist)", "world", "8")]
    assert float(world["hand_mpjpe_mm_mean"]) < 15.0
    assert float(world["hand_fscore@5mm_mean"]) > 0.3 and float(world["object_fscore@10mm_mean"]) > 0.5
    assert np.isfinite(float(r[("image-only (estimate wrist)", "gf", "8")]["hand_fscore@5mm_mean"]))
    capsys.readouterr()
    assert main(args + ["--dataset", f"dexycb:{dex.root}?partial=true", "--out", str(tmp_path / "ev0")]) == 0
    printed = capsys.readouterr().out
    assert "without a ground-truth hand mesh" in printed and "MPJPE and the object metrics" in printed
    r0 = _rows(tmp_path / "ev0")
    w0 = r0[("image-only (estimate wrist)", "world", "8")]
    assert np.isnan(float(w0["hand_fscore@5mm_mean"])) and np.isnan(float(w0["hand_chamfer_cm2_mean"]))
    assert float(w0["hand_mpjpe_mm_mean"]) < 15.0 and float(w0["object_fscore@10mm_mean"]) > 0.5
    assert np.isnan(float(r0[("image-only (estimate wrist)", "gf", "8")]["object_fscore@10mm_mean"]))
    # SVHO's own protocol (annotated wrist) on the same cached import
    assert main(["eval", "multiview", "--dataset", f"dexycb:{dex.root}?partial=true", "--split", "test",
                 "--method", "svho", "--wrist", "gt", "--fusion", "mean", "--view-counts", "8", "--repeats", "1",
                 "--max-frames", "1", "--samples", "1000", "--out", str(tmp_path / "sv")]) == 0
    printed = capsys.readouterr().out
    assert "using the import" in printed and "without a ground-truth hand mesh" in printed
    sv = {(r["fusion"], r["align"], r["views"]): r for r in csv.DictReader(open(tmp_path / "sv" / "multiview.csv"))}
    assert np.isfinite(float(sv[("mean", "hand-frame", "8")]["object_fscore@10mm_mean"]))
    assert np.isnan(float(sv[("mean", "hand-frame", "8")]["hand_fscore@5mm_mean"]))


def test_import_needs_only_the_base_install(dex, tmp_path):
    """`hoi dataset import` (MANO hand included) runs with the extras' heavy packages unimportable."""
    import subprocess
    import sys
    import textwrap

    heavy = ("torch", "bpy", "trimesh", "scipy", "skimage", "pybullet", "matplotlib", "embreex", "safetensors")
    out = tmp_path / "light"
    code = textwrap.dedent(f"""
        import importlib.abc, sys
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] in {heavy!r}:
                    raise ImportError(f"blocked heavy module {{name}}")
        sys.meta_path.insert(0, Block())
        from hoi_core.cli.main import main
        rc = main(["dataset", "import", {f"dexycb:{dex.root}?partial=1"!r}, "--out", {str(out)!r},
                   "--mano", {str(dex.mano)!r}, "--limit", "1", "--no-progress"])
        assert rc == 0, rc
        print("light-ok", sorted(m for m in sys.modules if m.split(".")[0] in {heavy!r}))
    """)
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=str(tmp_path))
    assert r.returncode == 0, r.stderr[-3000:]
    assert "light-ok []" in r.stdout and (out / "frames").is_dir()
