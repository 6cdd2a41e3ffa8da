"""``hoi hand export``."""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from hoi_core.cli.main import main
from hoi_core.hand import numpy_hand, poses


@pytest.mark.parametrize("ext", [".glb", ".obj", ".ply"])
def test_export_formats(tmp_path, ext):
    out = tmp_path / f"hand{ext}"
    assert main(["hand", "export", "--pose", "fist", "--out", str(out)]) == 0
    meta = json.loads(out.with_suffix(".json").read_text())
    assert meta["pose"] == "fist" and len(meta["joints"]) == 21 and len(meta["betas"]) == 10
    m = trimesh.load(out, force="mesh", process=False)
    v, j = numpy_hand.forward_numpy(numpy_hand.builtin_arrays(), hand_pose=poses.PRESETS["fist"])
    assert len(m.faces) == len(numpy_hand.builtin_arrays()["faces"])
    np.testing.assert_allclose(meta["joints"], j, atol=1e-6)
    np.testing.assert_allclose(m.bounds, [v.min(0), v.max(0)], atol=1e-5)
    assert not list(tmp_path.glob(".*tmp*"))


def test_export_random_betas_left(tmp_path):
    out = tmp_path / "sub" / "h.ply"
    betas = [str(x) for x in np.linspace(-1, 1, 10)]
    assert main(["hand", "export", "--pose", "random", "--seed", "3", "--side", "left",
                 "--betas", *betas, "--out", str(out)]) == 0
    a = json.loads(out.with_suffix(".json").read_text())
    main(["hand", "export", "--pose", "random", "--seed", "3", "--side", "left",
          "--betas", *betas, "--out", str(tmp_path / "h2.ply")])
    b = json.loads((tmp_path / "h2.json").read_text())
    assert a["hand_pose"] == b["hand_pose"] and a["side"] == "left" and a["watertight"]


def test_export_bad_arguments(tmp_path, capsys):
    out = str(tmp_path / "h.glb")
    with pytest.raises(SystemExit) as e:
        main(["hand", "export", "--pose", "wave", "--out", out])
    assert e.value.code == 2 and "invalid choice: 'wave'" in capsys.readouterr().err
    assert main(["hand", "export", "--betas", "1", "2", "--out", out]) == 2
    assert "exactly 10 values, got 2" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:   # refused by the --betas type, before anything runs
        main(["hand", "export", "--betas", *(["0"] * 9), "nan", "--out", out])
    assert e.value.code == 2 and "finite" in capsys.readouterr().err
    assert main(["hand", "export", "--out", str(tmp_path / "h.stl")]) == 2
    assert "--out must end in" in capsys.readouterr().err
    assert main(["hand", "export", "--mano", str(tmp_path / "no.pkl"), "--out", out]) == 2
    assert "file not found" in capsys.readouterr().err
    assert not list(tmp_path.iterdir())
