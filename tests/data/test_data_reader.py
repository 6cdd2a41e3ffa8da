"""hoi_core.data.reader and hoi_core.data.frames: frames, views, meshes, the frame-list, wTh and side rules."""
from __future__ import annotations

import numpy as np
import pytest

from hoi_core.data import format as fmt
from hoi_core.data.reader import Dataset
from hoi_core.errors import InputError


def _project(K, cTw, X):
    p = X @ cTw[:3, :3].T + cTw[:3, 3]
    return (p @ K.T)[:, :2] / p[:, 2:3]


def test_dataset_frames_views_and_arrays(dataset_dir):
    ds = Dataset(dataset_dir)
    assert ds.ids == ["000000", "000001"] and len(ds) == 2
    assert ds.split("train") == ["000000"] and ds.split("val") == ["000001"]
    assert ds.info["labels"] == fmt.LABELS and ds.info["depth"]["background"] == 0.0
    fr = ds[1]
    assert fr.id == "000001" and fr.split == "val" and len(fr.views) == 2
    v = fr.views[0]
    assert v.size == (64, 48)
    assert v.rgb.shape == (48, 64, 3) and v.rgb.dtype == np.uint8
    assert v.mask.shape == (48, 64) and set(np.unique(v.mask)) <= set(fmt.LABEL_NAMES)
    assert v.depth.dtype == np.float32 and ((v.depth > 0) == (v.mask > 0)).all()
    assert v.normal.shape == (48, 64, 3)
    assert np.allclose(v.joints2d, _project(v.K, v.cTw, fr.joints3d_world))
    assert np.allclose(fr.joints3d_world, fr.joints3d_hand @ fr.wTh[:3, :3].T + fr.wTh[:3, 3])


def test_meshes_in_world_and_hand_frame(dataset_dir):
    fr = Dataset(dataset_dir)[0]
    plan = np.load(dataset_dir / "plan" / "000000" / "hand.npz")
    vw, f = fr.hand_mesh()
    vh, _ = fr.hand_mesh("hand")
    assert np.array_equal(f, plan["faces"])
    assert np.allclose(vh, plan["vertices"], atol=1e-6)
    assert np.allclose(vw, plan["vertices"] @ fr.wTh[:3, :3].T + fr.wTh[:3, 3], atol=1e-6)
    ov, _ = fr.object_mesh()
    assert ov.shape[1] == 3


def test_reader_errors_name_the_file(tmp_path):
    with pytest.raises(InputError, match="not a dataset"):
        Dataset(tmp_path)
