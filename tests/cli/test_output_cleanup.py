"""A command that fails at its output path leaves no temporary file behind (field report, issue 17
item 7: `hoi hand export` and `hoi eval meshes --out` left temporaries; every writer now goes
through hoi_core.atomic)."""
from __future__ import annotations

import os

import numpy as np
import trimesh

from hoi_core.cli.main import main


def _run(argv):
    try:
        return main(argv)
    except OSError:  # the failure itself (a folder where the file should go) is not what is tested
        return None


def test_hand_export_onto_a_folder_leaves_nothing(tmp_path):
    (tmp_path / "hand.ply").mkdir()
    assert _run(["hand", "export", "--out", str(tmp_path / "hand.ply")]) not in (0,)
    assert os.listdir(tmp_path) == ["hand.ply"] and os.listdir(tmp_path / "hand.ply") == []
    assert main(["hand", "export", "--out", str(tmp_path / "ok.ply")]) == 0
    assert sorted(os.listdir(tmp_path)) == ["hand.ply", "ok.json", "ok.ply"]
    assert len(trimesh.load(tmp_path / "ok.ply").vertices) > 0


def test_eval_meshes_csv_onto_a_folder_leaves_nothing(tmp_path):
    for name, r in (("gt.npz", 0.05), ("pred.npz", 0.052)):
        m = trimesh.creation.icosphere(3, radius=r)
        np.savez(tmp_path / name, vertices=np.asarray(m.vertices, np.float32), faces=np.asarray(m.faces, np.int32))
    (tmp_path / "r.csv").mkdir()
    rc = _run(["eval", "meshes", "--pred", str(tmp_path / "pred.npz"), "--gt", str(tmp_path / "gt.npz"),
               "--part", "object", "--align", "hand-frame", "--samples", "2000", "--out", str(tmp_path / "r.json"),
               "--csv", str(tmp_path / "r.csv")])
    assert rc not in (0,)
    assert sorted(os.listdir(tmp_path)) == ["gt.npz", "pred.npz", "r.csv", "r.json"]
