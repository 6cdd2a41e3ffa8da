"""hoi_core.data.reader: frames, views, meshes, wrist-centred crops with adjusted intrinsics."""
from __future__ import annotations

import numpy as np
import pytest

from hoi_core.data import format as fmt
from hoi_core.data.reader import Dataset, crop_view, wrist_crop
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


def test_integer_crop_at_scale_one_is_a_plain_slice(dataset_dir):
    v = Dataset(dataset_dir)[0].views[0]
    c = crop_view(v, center_uv=(30.0, 20.0), box_size=16, out_size=16)
    assert np.array_equal(c["mask"], v.mask[12:28, 22:38])
    assert np.array_equal(c["rgb"], v.rgb[12:28, 22:38])
    assert np.array_equal(c["depth"], v.depth[12:28, 22:38])
    K = c["K"]
    assert K[0, 2] == pytest.approx(v.K[0, 2] - 22) and K[1, 2] == pytest.approx(v.K[1, 2] - 12)


def test_wrist_crop_adjusts_intrinsics_consistently(dataset_dir):
    fr = Dataset(dataset_dir)[0]
    for v in fr.views:
        c = wrist_crop(v, out_size=96, box_m=0.3)
        # the wrist lands in the crop centre and every joint projects through the new K
        assert np.allclose(c["joints2d"][0], [48, 48], atol=1e-6)
        assert np.allclose(_project(c["K"], c["cTw"], fr.joints3d_world), c["joints2d"], atol=1e-6)
        # the box covers 0.3 m at the wrist depth
        side = c["box"][2]
        assert side == pytest.approx(v.K[0, 0] * 0.3 / v.annotation["joints_z"][0])
        assert c["rgb"].shape == (96, 96, 3) and c["mask"].shape == (96, 96)
        # nearest resampling: each crop pixel holds the label of the source pixel under its centre
        ii, jj = np.meshgrid(np.arange(96), np.arange(96), indexing="ij")
        x = c["box"][0] + (jj + 0.5) * side / 96
        y = c["box"][1] + (ii + 0.5) * side / 96
        inside = (x >= 0) & (x < v.size[0]) & (y >= 0) & (y < v.size[1])
        src = v.mask[np.floor(y[inside]).astype(int), np.floor(x[inside]).astype(int)]
        assert np.array_equal(c["mask"][inside], src)
        assert (c["mask"][~inside] == 0).all()


def test_reader_errors_name_the_file(tmp_path):
    with pytest.raises(InputError, match="not a dataset"):
        Dataset(tmp_path)
    v = None
    with pytest.raises(InputError, match="box_size"):
        crop_view(v, (0, 0), 0)
