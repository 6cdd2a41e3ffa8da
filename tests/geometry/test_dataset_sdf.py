"""`hoi dataset sdf` over a tiny dataset folder of the documented layout."""
import json

import numpy as np
import trimesh

from hoi_core.cli.main import main
from hoi_core.geometry.dataset_sdf import load_frame_sdf
from hoi_core.geometry.grid import hand_grid
from hoi_core.geometry.transforms import axis_angle_to_matrix, make


def _frame(root, fid, wTh, broken=False):
    d = root / "frames" / fid
    (d / "meshes").mkdir(parents=True)
    hand = trimesh.creation.box((0.12, 0.08, 0.03))            # hand frame: centred at x = 6 cm
    hand.apply_translation([0.06, 0.0, 0.0])
    obj = trimesh.creation.icosphere(3, radius=0.03)
    obj.apply_translation([0.08, 0.0, -0.05])
    for m, name in ((hand, "hand"), (obj, "object")):
        m.apply_transform(wTh)                                  # stored in the WORLD frame
        m.export(d / "meshes" / f"{name}.ply")
    ann = {"hand": {"wTh": wTh.tolist()}}
    (d / "annotations.json").write_text("{broken" if broken else json.dumps(ann))


def test_dataset_sdf_writes_skips_and_reports(tmp_path, capsys):
    wTh = make(axis_angle_to_matrix([0.3, 0.5, -0.2]), [0.4, -0.1, 0.9])
    _frame(tmp_path, "000000", wTh)
    _frame(tmp_path, "000001", np.eye(4))
    _frame(tmp_path, "000002", np.eye(4), broken=True)
    rc = main(["dataset", "sdf", str(tmp_path), "--res", "32"])
    assert rc == 1                                          # one failed frame
    err = capsys.readouterr()
    assert "2 written" in err.out and "1 failed" in err.out and "000002" in err.err
    z = load_frame_sdf(tmp_path / "frames" / "000000" / "sdf_32.npz")
    g = hand_grid(32)
    assert z["grid"] == g and z["hand"].shape == (32, 32, 32) and z["trunc"] == 0.02
    # in the hand frame: box centre (6 cm, 0, 0) is inside the hand, sphere centre inside the object
    i = np.round(g.point_to_index([0.06, 0.0, 0.0])).astype(int)
    assert z["hand"][tuple(i)] < 0
    j = np.round(g.point_to_index([0.08, 0.0, -0.05])).astype(int)
    assert z["object"][tuple(j)] == np.float32(-0.02)
    # the world pose does not matter: both frames give the same hand-frame grids
    z1 = load_frame_sdf(tmp_path / "frames" / "000001" / "sdf_32.npz")
    assert np.abs(z1["hand"] - z["hand"]).max() < 1e-4
    assert not list((tmp_path / "frames" / "000000").glob(".tmp-*"))
    rc = main(["dataset", "sdf", str(tmp_path), "--res", "32"])
    assert "2 already done" in capsys.readouterr().out
