"""File > Import > Hand-Object Result: collection, objects, rig, cameras, images, per-view
reconstructions; .blend round trip; malformed input reported with the scene unchanged."""
from __future__ import annotations

import json

import numpy as np
import pytest

from addon_fixtures import evaluated_world_vertices, make_frame, make_result


def _scene_snapshot(bpy):
    return {
        "objects": sorted(o.name for o in bpy.data.objects),
        "meshes": len(bpy.data.meshes), "materials": len(bpy.data.materials),
        "armatures": len(bpy.data.armatures), "cameras": len(bpy.data.cameras),
        "images": len(bpy.data.images), "collections": sorted(c.name for c in bpy.data.collections),
        "res": (bpy.context.scene.render.resolution_x, bpy.context.scene.render.resolution_y),
    }


def _check_imported(bpy, coll, res):
    from bpy_extras.object_utils import world_to_camera_view
    import mathutils

    objs = {o.name: o for o in coll.all_objects}
    hand = next(o for o in coll.objects if o.get("hoi_part") == "hand" and o.type == "MESH")
    obj = next(o for o in coll.objects if o.get("hoi_part") == "object")
    arm = next(o for o in coll.objects if o.type == "ARMATURE")
    assert len(hand.data.vertices) == len(res.hand.vertices)
    assert len(hand.data.polygons) == len(res.hand.faces)
    assert len(obj.data.vertices) == len(res.object.vertices)
    # units: metres, world frame; the skinned, posed hand equals the stored world mesh
    hv = evaluated_world_vertices(bpy, hand)
    assert np.abs(hv - res.mesh_w("hand").vertices).max() < 1e-4
    ov = evaluated_world_vertices(bpy, obj)
    assert np.abs(ov - res.mesh_w("object").vertices).max() < 1e-6
    # armature: MANO's 16 joint names, posed joints where the result says
    names = [b.name for b in arm.data.bones]
    from hoi_core.hand import JOINT_NAMES

    assert tuple(names) == tuple(JOINT_NAMES)
    rig = __import__("hoi_toolkit").rig
    J = rig.joint_positions(arm)
    assert np.abs(J - res.joints_w[list(rig.JOINT_TO_KEYPOINT)]).max() < 1e-5
    assert {vg.name for vg in hand.vertex_groups} == set(JOINT_NAMES)
    assert hand.modifiers["Armature"].object == arm
    # vertex colours and materials
    assert hand.data.color_attributes.get("Col") is not None
    assert hand.active_material is not None and obj.active_material is not None
    # cameras: intrinsics from K; project the 21 joints both ways
    cams = sorted((o for o in coll.all_objects if o.type == "CAMERA"), key=lambda o: o["hoi_view"])
    assert [c["hoi_view"] for c in cams] == ["00", "01", "02"]
    scene = bpy.context.scene
    for cam, view in zip(cams, res.views):
        r = scene.render
        r.resolution_x, r.resolution_y = view.width, view.height
        r.pixel_aspect_x, r.pixel_aspect_y = cam["hoi_pixel_aspect"]
        bpy.context.view_layer.update()
        assert cam.data.lens == pytest.approx(view.K[0, 0] * cam.data.sensor_width / view.width, rel=1e-5)
        uv_cv = view.project(res.joints_w)
        uv_bl = []
        for p in res.joints_w:
            ndc = world_to_camera_view(scene, cam, mathutils.Vector(p))
            uv_bl.append((ndc.x * view.width, (1 - ndc.y) * view.height))
        err = np.abs(np.array(uv_bl) - uv_cv).max()
        assert err <= 0.5, (view.name, err)
        # the input image is the camera's background
        bg = cam.data.background_images[0]
        assert cam.data.show_background_images and bg.image is not None
        assert tuple(bg.image.size) == (view.width, view.height)
    # per-view reconstructions in their own sub-collection, placed with wTh
    pv = [o for o in coll.all_objects if o.get("hoi_view") is not None and o.type == "MESH"]
    assert sorted(o.name for o in pv) == ["hand (view 00)", "object (view 01)"]
    for o in pv:
        np.testing.assert_allclose(np.array(o.matrix_basis), res.wTh, atol=1e-6)
    return objs


def test_import_generated_result(registered, result_dir):
    import bpy

    out, res = result_dir
    rc = bpy.ops.import_scene.hoi_result(filepath=str(out / "result.json"))
    assert rc == {"FINISHED"}
    coll = bpy.data.collections["HOI res"]
    assert coll.name in bpy.context.scene.collection.children
    # the scene's render size follows the first view
    assert (bpy.context.scene.render.resolution_x, bpy.context.scene.render.resolution_y) == (256, 256)
    _check_imported(bpy, coll, res)


def test_import_folder_and_save_reload(registered, result_dir, tmp_path):
    import bpy

    out, res = result_dir
    assert bpy.ops.import_scene.hoi_result(filepath=str(out)) == {"FINISHED"}
    blend = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    assert "HOI res" not in bpy.data.collections
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    coll = bpy.data.collections["HOI res"]
    assert coll["hoi_result"] == str(out)
    _check_imported(bpy, coll, res)


def test_repose_through_armature(registered, result_dir):
    import bpy
    from hoi_core.hand import numpy_hand, poses

    out, res = result_dir
    bpy.ops.import_scene.hoi_result(filepath=str(out))
    coll = bpy.data.collections["HOI res"]
    arm = next(o for o in coll.objects if o.type == "ARMATURE")
    hand = next(o for o in coll.objects if o.type == "MESH" and o.get("hoi_part") == "hand")
    bpy.context.view_layer.objects.active = arm
    assert bpy.ops.hoi.pose_hand(pose="fist") == {"FINISHED"}
    p = res.hand_params
    v, _ = numpy_hand.forward_numpy(numpy_hand.builtin_arrays("right"), np.array(p["global_orient"]),
                                    poses.preset("fist", "right"), np.array(p["betas"]), np.array(p["transl"]))
    assert np.abs(evaluated_world_vertices(bpy, hand) - v).max() < 1e-4


def test_hand_shape_changes_after_import_and_keeps_the_pose(registered, result_dir):
    """Issue 17: the hand's shape could not be changed after it was added. `hoi.hand_shape` gives the
    rig new betas: the skinned hand equals the model with the new shape, the same pose and placement."""
    import bpy
    from hoi_core.hand import numpy_hand, poses

    out, res = result_dir
    bpy.ops.import_scene.hoi_result(filepath=str(out))
    coll = bpy.data.collections["HOI res"]
    arm = next(o for o in coll.objects if o.type == "ARMATURE")
    hand = next(o for o in coll.objects if o.type == "MESH" and o.get("hoi_part") == "hand")
    bpy.context.view_layer.objects.active = arm
    assert bpy.ops.hoi.pose_hand(pose="fist") == {"FINISHED"}
    p = res.hand_params
    betas = np.array([1.5, -1.0, 0.5, 0.0, 0.8, 0.0, 0.0, -0.5, 0.0, 0.3])
    assert bpy.ops.hoi.hand_shape(betas=betas.tolist()) == {"FINISHED"}
    assert np.allclose(arm["hoi_betas"], betas)
    arrays = numpy_hand.builtin_arrays("right")
    fist = poses.preset("fist", "right")
    v, _ = numpy_hand.forward_numpy(arrays, np.array(p["global_orient"]), fist, betas, np.array(p["transl"]))
    got = evaluated_world_vertices(bpy, hand)
    assert np.abs(got - v).max() < 1e-4
    v_old, _ = numpy_hand.forward_numpy(arrays, np.array(p["global_orient"]), fist, np.array(p["betas"]),
                                        np.array(p["transl"]))
    assert np.abs(got - v_old).max() > 2e-3   # the shape did change
    # back to the original shape: the hand is as imported and posed
    assert bpy.ops.hoi.hand_shape(betas=list(p["betas"])) == {"FINISHED"}
    assert np.abs(evaluated_world_vertices(bpy, hand) - v_old).max() < 1e-4


def test_joints_rig_without_parameters(registered, tmp_path):
    import bpy

    out, res = make_result(tmp_path, params=False, per_view=False, colors=False, name="noparams")
    rc = bpy.ops.import_scene.hoi_result(filepath=str(out))
    assert rc == {"FINISHED"}
    coll = bpy.data.collections["HOI noparams"]
    arm = next(o for o in coll.objects if o.type == "ARMATURE")
    hand = next(o for o in coll.objects if o.type == "MESH" and o.get("hoi_part") == "hand")
    assert arm["hoi_rig"] == "joints"
    rig = __import__("hoi_toolkit").rig
    assert np.abs(rig.joint_positions(arm) - res.joints_w[list(rig.JOINT_TO_KEYPOINT)]).max() < 1e-6
    # rest pose = the stored shape; every vertex is weighted
    assert np.abs(evaluated_world_vertices(bpy, hand) - res.mesh_w("hand").vertices).max() < 1e-5
    assert all(len(v.groups) >= 1 for v in hand.data.vertices)
    # bending a finger moves its tip but not the wrist region
    before = evaluated_world_vertices(bpy, hand)
    pb = arm.pose.bones["index1"]
    pb.rotation_mode = "XYZ"
    pb.rotation_euler = (0.0, 0.0, 0.8)
    bpy.context.view_layer.update()
    moved = np.linalg.norm(evaluated_world_vertices(bpy, hand) - before, axis=1)
    tip = int(np.argmin(np.linalg.norm(res.mesh_w("hand").vertices - res.joints_w[8], axis=1)))
    wrist = int(np.argmin(np.linalg.norm(res.mesh_w("hand").vertices - res.joints_w[0], axis=1)))
    assert moved[tip] > 0.01 and moved[wrist] < 1e-6


def test_import_no_joints_no_rig(registered, tmp_path):
    import bpy

    out, _ = make_result(tmp_path, params=False, joints=False, per_view=False, name="bare")
    assert bpy.ops.import_scene.hoi_result(filepath=str(out)) == {"FINISHED"}
    coll = bpy.data.collections["HOI bare"]
    assert not [o for o in coll.all_objects if o.type == "ARMATURE"]


def test_import_frame_folder_directly(registered, tmp_path):
    import bpy

    frame, src = make_frame(tmp_path)
    assert bpy.ops.import_scene.hoi_result(directory=str(frame)) == {"FINISHED"}
    coll = bpy.data.collections["HOI 000007"]
    assert coll["hoi_source"] == "ground-truth"
    assert len([o for o in coll.all_objects if o.type == "CAMERA"]) == 3


@pytest.mark.parametrize("name", ["scene.json", "annotations.json"])
def test_dropping_a_frame_file_imports_its_frame(registered, tmp_path, name):
    """Issue 17: a frame's scene.json or annotations.json dropped on the viewport (the FileHandler's
    filepath) imports that frame; the same file outside a rendered frame is a clear error."""
    import bpy

    frame, src = make_frame(tmp_path)
    if not (frame / name).exists():   # the fixture frame has no annotations; a rendered one has both files
        (frame / name).write_text(json.dumps({"id": "000007"}))
    before = set(bpy.data.collections.keys())
    assert bpy.ops.import_scene.hoi_result(filepath=str(frame / name)) == {"FINISHED"}
    new = [bpy.data.collections[k] for k in set(bpy.data.collections.keys()) - before]
    tops = [c for c in new if c.name.startswith("HOI 000007")]
    assert len(tops) == 1 and tops[0]["hoi_source"] == "ground-truth"
    assert len([o for o in tops[0].all_objects if o.type == "CAMERA"]) == 3
    planned = tmp_path / "planned"
    planned.mkdir()
    (planned / name).write_text((frame / name).read_text())    # no views/ beside it
    with pytest.raises(RuntimeError, match="not in a rendered frame folder"):
        bpy.ops.import_scene.hoi_result(filepath=str(planned / name))


def _corrupt_cases(out):
    def bad_json():
        (out / "result.json").write_text("{")

    def missing_mesh():
        (out / "meshes" / "object_w.npz").unlink()

    def nan_camera():
        d = json.loads((out / "result.json").read_text())
        d["views"][2]["K"][0][0] = float("nan")
        (out / "result.json").write_text(json.dumps(d))

    def missing_image():
        (out / "views" / "01.png").unlink()

    return {"bad_json": bad_json, "missing_mesh": missing_mesh, "nan_camera": nan_camera,
            "missing_image": missing_image}


@pytest.mark.parametrize("case", ["bad_json", "missing_mesh", "nan_camera", "missing_image", "missing_folder",
                                  "not_json_file"])
def test_malformed_reports_and_leaves_scene_unchanged(registered, tmp_path, case, capsys):
    import bpy

    out, _ = make_result(tmp_path, name="bad")
    path = out
    if case == "missing_folder":
        path = tmp_path / "does-not-exist"
    elif case == "not_json_file":
        path = tmp_path / "bad_img0.png"
    else:
        _corrupt_cases(out)[case]()
    # something already in the scene, to check it is untouched
    bpy.ops.mesh.primitive_cube_add()
    before = _scene_snapshot(bpy)
    with pytest.raises(RuntimeError) as e:  # bpy.ops raises on an ERROR report in background mode
        bpy.ops.import_scene.hoi_result(filepath=str(path))
    assert "Import failed" in str(e.value) or "not a result" in str(e.value)
    assert _scene_snapshot(bpy) == before


def test_failure_midway_removes_everything(registered, result_dir, monkeypatch):
    """A failure after the scene was touched (here: building the cameras) leaves nothing behind."""
    import bpy

    out, _ = result_dir
    addon = __import__("hoi_toolkit")

    def boom(*a, **k):
        raise RuntimeError("camera failure")

    monkeypatch.setattr(addon.camera, "apply_to_camera", boom)
    before = _scene_snapshot(bpy)
    with pytest.raises(RuntimeError, match="camera failure"):
        bpy.ops.import_scene.hoi_result(filepath=str(out))
    assert _scene_snapshot(bpy) == before
