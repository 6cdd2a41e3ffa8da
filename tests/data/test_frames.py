"""hoi_core.data.frames, the dataset access layer: one rule for the frame list, wTh and the side, one
PLY reader, and every reader going through it (old import paths kept as re-exports)."""
from __future__ import annotations

import ast
import json
from pathlib import Path

import numpy as np
import pytest

from hoi_core.data import format as fmt
from hoi_core.data import frames as F
from hoi_core.data.reader import Dataset, Frame
from hoi_core.errors import InputError

ROOT = Path(__file__).resolve().parents[2]


def _T(x):
    T = np.eye(4)
    T[:3, 3] = [x, 0.0, 0.5]
    return T


def _frame(root: Path, fid: str, ann=None, scene=None) -> Path:
    d = root / fmt.FRAMES / fid
    (d / "views" / "00").mkdir(parents=True)
    for name, doc in ((fmt.ANNOTATIONS_JSON, ann), (fmt.SCENE_JSON, scene)):
        if isinstance(doc, (bytes, str)):
            (d / name).write_bytes(doc if isinstance(doc, bytes) else doc.encode())
        elif doc is not None:
            (d / name).write_text(json.dumps(doc))
    return d


def _dataset(tmp_path, ids=("000000", "000001", "000002"), index=True) -> Path:
    root = tmp_path / "ds"
    for i, fid in enumerate(ids):
        _frame(root, fid, ann={"hand": {"wTh": _T(i).tolist()}, "views": []}, scene={"hand": {"side": "right"}})
    (root / fmt.DATASET_JSON).write_text(json.dumps(fmt.dataset_info()))
    if index:
        (root / fmt.INDEX).write_text('{"id": "000002", "split": "test"}\n{"id": "000000"}\n'
                                      '{"id": "000002", "split": "train"}\n')
    return root


# ------------------------------------------------------------------------------- the frame list
def test_list_frames_rule_with_index(tmp_path):
    root = _dataset(tmp_path)
    # index order, a repeated id keeps its first line, a line without "split" is "train";
    # a frame folder not listed (000001) is not a complete frame of this dataset
    assert [p.name for p in F.list_frames(root)] == ["000002", "000000"]
    assert [p.name for p in F.list_frames(root, "all")] == ["000002", "000000"]
    assert [p.name for p in F.list_frames(root, "train")] == ["000000"]
    assert [p.name for p in F.list_frames(root, "test")] == ["000002"]
    ds = Dataset(root)                                  # the object API follows the same rule
    assert ds.ids == ["000002", "000000"] and ds.split("train") == ["000000"] and ds.split("test") == ["000002"]


def test_list_frames_rule_without_index(tmp_path):
    root = _dataset(tmp_path, index=False)
    (root / fmt.FRAMES / ".tmp-000003").mkdir()          # a frame being written is never read
    assert [p.name for p in F.list_frames(root)] == ["000000", "000001", "000002"]
    with pytest.raises(InputError, match="index.jsonl is missing, so frames have no split"):
        F.list_frames(root, "train")
    ds = Dataset(root)                                  # used to be an empty dataset
    assert ds.ids == ["000000", "000001", "000002"] and ds.split("all") == ds.ids
    with pytest.raises(InputError, match="index.jsonl is missing, so frames have no split"):
        ds.split("train")


# ------------------------------------------------------------------------------------ the hand
def test_wTh_rule_annotations_then_scene(tmp_path):
    both = _frame(tmp_path, "a", ann={"hand": {"wTh": _T(1).tolist()}}, scene={"hand": {"wTh": _T(2).tolist()}})
    assert np.array_equal(F.frame_wTh(both), _T(1))                   # annotations first
    scene_only = _frame(tmp_path, "b", scene={"hand": {"wTh": _T(2).tolist()}})
    assert np.array_equal(F.frame_wTh(scene_only), _T(2))             # an image-only / add-on frame
    no_wTh = _frame(tmp_path, "c", ann={"hand": {}, "views": []}, scene={"hand": {"wTh": _T(3).tolist()}})
    assert np.array_equal(F.frame_wTh(no_wTh), _T(3))
    assert np.array_equal(Frame(str(tmp_path), "c").wTh, _T(3))       # Frame.wTh: the same rule


@pytest.mark.parametrize("ann,scene,message", [
    (b"{broken", {"hand": {"wTh": np.eye(4).tolist()}}, "annotations.json: not valid JSON"),
    (None, b"\xff\xfe", "scene.json: not valid JSON"),
    (None, None, "scene.json: missing"),
    ({"hand": {}}, {"hand": {}}, "no wTh in annotations.json or scene.json"),
    ({"hand": {"wTh": [[1, 0], [0, 1]]}}, None, r"annotations.json: hand.wTh: expected a finite \(4, 4\)"),
    ({"hand": {"wTh": (np.eye(4) * np.nan).tolist()}}, None, "annotations.json: hand.wTh"),
], ids=["corrupt-annotations", "corrupt-scene", "neither", "no-wTh", "not-4x4", "nan"])
def test_wTh_absent_or_corrupt_is_an_input_error(tmp_path, ann, scene, message):
    d = _frame(tmp_path, "f", ann=ann, scene=scene)
    with pytest.raises(InputError, match=message):
        F.frame_wTh(d)


def test_side_rule(tmp_path):
    assert F.frame_side(_frame(tmp_path, "none")) == "right"                       # no scene.json
    assert F.frame_side(_frame(tmp_path, "noside", scene={"hand": {}})) == "right"
    assert F.frame_side(_frame(tmp_path, "nohand", scene={"id": "x"})) == "right"
    left = _frame(tmp_path, "left", ann={"hand": {"side": "right", "wTh": np.eye(4).tolist()}, "views": []},
                  scene={"hand": {"side": "left"}})
    assert F.frame_side(left) == "left"                    # the input's own description, not the annotations
    assert Frame(str(tmp_path), "left").side == "left"
    for fid, scene, message in (("corrupt", b'{"hand": {"side": "le', "scene.json: not valid JSON"),
                                ("bad", {"hand": {"side": "both"}}, "hand.side 'both' is not right or left"),
                                ("list", {"hand": ["left"]}, "hand: expected an object")):
        with pytest.raises(InputError, match=message):
            F.frame_side(_frame(tmp_path, fid, scene=scene))


def test_reconstruct_corrupt_scene_json_is_an_error_not_a_right_hand(tmp_path):
    """Field report D12: `except Exception: pass` around scene.json gave a left hand side="right"."""
    from hoi_core.infer.image_only import _side_of
    from hoi_core.infer.reconstruct import reconstruct_frame

    d = _frame(tmp_path, "f", ann={"hand": {"wTh": np.eye(4).tolist()}}, scene=b'{"hand": {"side": "left"')
    # the side is an input: checked before the checkpoint is read (none exists here)
    with pytest.raises(InputError, match=r"f/scene.json: not valid JSON"):
        reconstruct_frame(d, tmp_path / "no-such.safetensors", views="0")
    with pytest.raises(InputError, match=r"f/scene.json: not valid JSON"):
        _side_of(d)                                   # the image-only route (hoi reconstruct's default)
    (d / fmt.SCENE_JSON).write_text(json.dumps({"hand": {"side": "left"}}))
    assert _side_of(d) == "left"
    (d / fmt.SCENE_JSON).unlink()
    assert _side_of(d) == "right"                     # a missing scene.json: right, as documented


# ------------------------------------------------------------------------------------ meshes
def test_load_mesh_world_and_hand(tmp_path):
    from hoi_core.objects.io import save_ply

    wTh = _T(0.3)
    d = _frame(tmp_path, "m", ann={"hand": {"wTh": wTh.tolist()}})
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float64) * 0.1
    (d / "meshes").mkdir()
    save_ply(v @ wTh[:3, :3].T + wTh[:3, 3], np.array([[0, 1, 2]]), d / fmt.OBJECT_PLY)
    vw, f = F.load_mesh(d, "object")
    assert vw.dtype == np.float64 and f.dtype == np.int64 and f.tolist() == [[0, 1, 2]]
    assert np.allclose(F.load_mesh(d, "object", "hand")[0], v, atol=1e-6)
    with pytest.raises(InputError, match="hand.ply: missing"):
        F.load_mesh(d, "hand")
    (d / fmt.OBJECT_PLY).write_bytes((d / fmt.OBJECT_PLY).read_bytes().replace(b"float x", b"float128 x"))
    with pytest.raises(InputError, match="object.ply"):
        F.load_mesh(d, "object")


# ------------------------------------------------------------------------------- one layer
def test_old_import_paths_are_the_layer():
    import hoi_core.eval.estimate as est
    import hoi_core.eval.ihoi as ihoi
    import hoi_core.eval.svho as svho
    import hoi_core.infer.evaluation as old_svho
    import hoi_core.infer.evaluation_estimate as old_est
    import hoi_core.infer.evaluation_ihoi as old_ihoi
    from hoi_core import result as R
    from hoi_core.data import ground_truth, sdf
    from hoi_core.geometry import dataset_sdf
    from hoi_core.train import datasets

    assert (old_svho, old_est, old_ihoi) == (svho, est, ihoi)
    assert old_svho._metric_row is svho._metric_row and old_est._gt is est._gt
    for name in ("list_frames", "frame_wTh", "frame_hand", "load_view", "load_sdf", "frames_with_sdf",
                 "view_names", "ViewData", "PARTS", "frame_side"):
        assert getattr(datasets, name) is getattr(F, name), name
    assert datasets._read_json is F.read_json
    assert dataset_sdf.process_dataset is sdf.process_dataset and dataset_sdf.write_sdf_npz is sdf.write_sdf_npz
    assert R.from_frame.__module__ == "hoi_core.result" and ground_truth.from_frame.__module__ == ground_truth.__name__


def _module_imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
        elif isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
    return out


def test_inference_does_not_import_training_code():
    """Field report D24: hoi_core/infer imported hoi_core/train (for its dataset readers)."""
    bad = {p.name: sorted(m for m in _module_imports(p) if m.startswith("hoi_core.train"))
           for p in (ROOT / "hoi_core" / "infer").glob("*.py")}
    assert not {k: v for k, v in bad.items() if v}, bad


def test_frame_readers_go_through_the_layer():
    """No module outside hoi_core/data parses a frame's JSON or PLY itself, or imports the old loaders."""
    offenders = []
    for p in list((ROOT / "hoi_core").rglob("*.py")):
        rel = p.relative_to(ROOT).as_posix()
        if rel.startswith("hoi_core/data/") or rel in ("hoi_core/train/datasets.py", "hoi_core/geometry/dataset_sdf.py"):
            continue
        mods = _module_imports(p)
        if "hoi_core.train.datasets" in mods or "hoi_core.geometry.dataset_sdf" in mods and "sdf_samples" not in rel:
            offenders.append(f"{rel}: imports the old loaders")
        src = p.read_text()
        if any(pat in src for pat in ('"scene.json").read_text', '"annotations.json").read_text',
                                      '"meshes" / "object.ply"', '"meshes" / f"{p}.ply"', '"meshes" / f"{part}.ply"')):
            offenders.append(f"{rel}: reads a frame file itself")
    assert not offenders, offenders


def test_sdf_bank_templates_read_meshes_through_the_one_reader(tmp_path):
    """D11: the SDF bank read template meshes with trimesh (a fourth PLY reader); now hoi_core.data.ply,
    so a malformed template mesh is an InputError naming the file, and the centre is the same."""
    from hoi_core.objects.io import save_ply
    from hoi_core.train.sdf_bank import read_templates

    root = tmp_path / "ds"
    wTh = _T(0.2)
    ann = {"hand": {"wTh": wTh.tolist(), "side": "right", "hand_pose": [0.0] * 45},
           "object": {"wTo": np.eye(4).tolist()}, "views": []}
    d = _frame(root, "000000", ann=ann, scene={"hand": {"side": "right"}})
    (root / fmt.INDEX).write_text('{"id": "000000", "split": "train"}\n')
    (d / "meshes").mkdir()
    v = np.array([[0.0, 0, 0], [0.1, 0, 0], [0, 0.1, 0], [0, 0, 0.1]])
    save_ply(v, np.array([[0, 1, 2], [0, 1, 3]]), d / fmt.OBJECT_PLY)
    (t,) = read_templates([root], "train")
    assert np.allclose(t.o_center, np.array([0.05, 0.05, 0.05]) - [0.2, 0.0, 0.5])
    (d / fmt.OBJECT_PLY).write_bytes((d / fmt.OBJECT_PLY).read_bytes().replace(b"float x", b"float128 x"))
    with pytest.raises(InputError, match="object.ply: header line .*float128"):
        read_templates([root], "train")


def test_frame_object_errors_name_the_file(tmp_path):
    _frame(tmp_path, "a", ann={"hand": {}}, scene={})                     # no "views"
    with pytest.raises(InputError, match="a/annotations.json: needs a 'views' list"):
        Frame(str(tmp_path), "a")
    _frame(tmp_path, "b", ann={"views": []})                              # no scene.json
    with pytest.raises(InputError, match="b/scene.json: missing"):
        Frame(str(tmp_path), "b")
    _frame(tmp_path, "c", ann=b"\xff", scene={})
    with pytest.raises(InputError, match="c/annotations.json: not valid JSON"):
        Frame(str(tmp_path), "c")
