"""Ground truth of a real Cycles render (bpy, 128², 2 views) against ray casts of the meshes."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage

import render_scenes as scenes
from hoi_core.scene import spec as S
from render_jobs import exr, job


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    root = str(tmp_path_factory.mktemp("geom"))
    scenes.write_job(root, 1, width=128, height=128, n_views=2, samples=4)
    summary = job.render_job(root, progress=False)
    assert summary == {"rendered": 1, "failed": 0, "skipped": 0, "total": 1}
    sd = os.path.join(root, "plan", "000000")
    sp = S.load(os.path.join(sd, "scene.json"))
    views = []
    for i, cam in enumerate(sp["cameras"]):
        vd = os.path.join(root, "frames", "000000", "views", f"{i:02d}")
        d = exr.read_channels(os.path.join(vd, "depth.exr"))
        n = exr.read_channels(os.path.join(vd, "normal.exr"))
        views.append({
            "cam": cam,
            "mask": np.array(Image.open(os.path.join(vd, "mask.png"))),
            "rgb": np.array(Image.open(os.path.join(vd, "rgb.png"))),
            "depth": d["Z"], "normal": np.stack([n["X"], n["Y"], n["Z"]], -1),
            "ref": scenes.raycast(sp, sd, cam),
        })
    return {"root": root, "spec": sp, "spec_dir": sd, "views": views}


def test_view_files_and_types(rendered):
    for v in rendered["views"]:
        H, W = v["cam"]["height"], v["cam"]["width"]
        assert v["rgb"].shape == (H, W, 3) and v["rgb"].dtype == np.uint8
        assert v["mask"].shape == (H, W) and v["mask"].dtype == np.uint8
        assert v["depth"].dtype == np.float32 and v["normal"].dtype == np.float32
        assert set(np.unique(v["mask"])) <= {0, 1, 2, 3, 4}
        assert 20 < v["rgb"].mean() < 235  # lit, not black or blown out
        bg = v["mask"] == 0
        assert (v["depth"][bg] == 0).all() and (v["depth"][~bg] > 0).all()
        assert (v["normal"][bg] == 0).all()
        assert np.allclose(np.linalg.norm(v["normal"][~bg], axis=-1), 1.0, atol=1e-5)


def test_depth_backprojects_onto_the_mesh_surfaces(rendered):
    import trimesh

    ms = scenes.world_meshes(rendered["spec"], rendered["spec_dir"])
    hand_obj = trimesh.util.concatenate([ms[0][1], ms[1][1]])
    for v in rendered["views"]:
        K, cTw = np.asarray(v["cam"]["K"]), np.asarray(v["cam"]["cTw"])
        rows, cols = np.nonzero(np.isin(v["mask"], (1, 2)))
        assert len(rows) > 500
        z = v["depth"][rows, cols].astype(np.float64)
        pc = np.stack([(cols + 0.5 - K[0, 2]) / K[0, 0] * z, (rows + 0.5 - K[1, 2]) / K[1, 1] * z, z], 1)
        pw = (pc - cTw[:3, 3]) @ cTw[:3, :3]
        _, dist, _ = trimesh.proximity.closest_point(hand_obj, pw)
        assert np.median(dist) <= 1e-3, np.median(dist)
        assert np.percentile(dist, 90) <= 2e-3


def test_mask_labels_match_ray_casts(rendered):
    for v in rendered["views"]:
        ref = v["ref"][0]
        for label in (1, 2, 3, 4):
            a, b = v["mask"] == label, ref == label
            assert b.sum() > 100, f"label {label} barely visible in the test view"
            iou = (a & b).sum() / (a | b).sum()
            assert iou >= 0.97, (label, iou)


def test_normals_match_mesh_normals_in_the_camera_frame(rendered):
    for v in rendered["views"]:
        ref_label, _, ref_n = v["ref"]
        for label in (1, 2, 3, 4):
            sel = ndimage.binary_erosion((v["mask"] == label) & (ref_label == label))
            assert sel.sum() > 50
            cos = np.clip((v["normal"][sel] * ref_n[sel]).sum(-1), -1, 1)
            ang = np.degrees(np.arccos(cos))
            assert np.median(ang) <= 2.0, (label, np.median(ang))
        # OpenCV camera frame: visible surfaces face the camera (negative z mostly)
        assert (v["normal"][v["mask"] > 0][:, 2] < 0.05).mean() > 0.99


def test_projected_joints_fall_inside_the_hand_mask(rendered):
    ann = json.load(open(os.path.join(rendered["root"], "frames", "000000", "annotations.json")))
    assert len(ann["views"]) == len(rendered["views"])
    for a, v in zip(ann["views"], rendered["views"]):
        uv = np.asarray(a["joints2d"])
        assert uv.shape == (21, 2)
        jz = np.asarray(a["joints_z"])
        n_checked = 0
        for (u, vv), z, inside in zip(uv, jz, a["joints_in_image"]):
            assert inside
            r, c = int(np.floor(vv)), int(np.floor(u))
            if v["mask"][r, c] != 1:
                # only allowed when something else is in front of the joint (occlusion)
                assert v["depth"][r, c] < z, (u, vv, v["mask"][r, c])
            else:
                n_checked += 1
        assert n_checked >= 15


def test_annotations_are_consistent_with_the_spec(rendered):
    ann = json.load(open(os.path.join(rendered["root"], "frames", "000000", "annotations.json")))
    sp = rendered["spec"]
    wTh = np.asarray(sp["hand"]["wTh"])
    jh = np.asarray(sp["hand"]["joints_h"])
    assert np.allclose(ann["hand"]["joints3d_world"], jh @ wTh[:3, :3].T + wTh[:3, 3])
    assert ann["hand"]["hand_pose"] == sp["hand"]["hand_pose"]
    assert ann["object"]["wTo"] == sp["object"]["wTo"]
    import trimesh
    hand = trimesh.load(os.path.join(rendered["root"], "frames", "000000", "meshes", "hand.ply"), process=False)
    ref = scenes.world_meshes(sp, rendered["spec_dir"])[0][1]
    assert np.allclose(hand.vertices, ref.vertices, atol=1e-6)
    assert np.array_equal(hand.faces, ref.faces)
