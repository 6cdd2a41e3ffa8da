"""Reconstruct from the panel with a real (tiny) SVHO checkpoint (Method: SVHO): from a frame folder,
and from cameras with images in the scene; the scene -> frame folder writer; the hand armature's wTh.
The other methods' command lines: test_addon_reconstruct_method.py."""
from __future__ import annotations

import json
import os

import numpy as np
import pytest


def _objects(coll):
    """Objects of a collection and its children (explicit walk; see docs/addon.md)."""
    out = list(coll.objects)
    for c in coll.children:
        out += _objects(c)
    return out


def _world_vertices(obj):
    co = np.empty(len(obj.data.vertices) * 3)
    obj.data.vertices.foreach_get("co", co)
    M = np.array(obj.matrix_world)
    return co.reshape(-1, 3) @ M[:3, :3].T + M[:3, 3]


def _wTh(frame):
    return np.array(json.loads((frame / "annotations.json").read_text())["hand"]["wTh"])


def artist_cameras(addon, frame, names, wrist_scale=1.0):
    """Cameras set up by hand as an artist would: each view's camera with its rgb.png as the
    background image (render size from the scene, no hoi_* properties), and a plain empty at the
    wrist (scaled for visibility: the scale must not matter)."""
    import bpy
    import mathutils

    scene = bpy.context.scene
    cams = []
    for n in names:
        cam = json.loads((frame / "views" / n / "camera.json").read_text())
        data = bpy.data.cameras.new(f"photo {n}")
        obj = bpy.data.objects.new(f"photo {n}", data)
        scene.collection.objects.link(obj)
        addon.camera.apply_to_camera(obj, scene, np.array(cam["K"]), np.array(cam["cTw"]), cam["width"],
                                     cam["height"], set_resolution=True)
        for k in ("hoi_resolution", "hoi_pixel_aspect"):
            del obj[k]
        obj.scale = (2.0, 2.0, 2.0)
        bg = data.background_images.new()
        bg.image = bpy.data.images.load(str(frame / "views" / n / "rgb.png"))
        data.show_background_images = True
        cams.append(obj)
    wrist = bpy.data.objects.new("my wrist", None)
    scene.collection.objects.link(wrist)
    wrist.matrix_world = mathutils.Matrix(_wTh(frame).tolist()) @ mathutils.Matrix.Scale(wrist_scale, 4)
    bpy.context.view_layer.update()
    return cams, wrist


def _check_reconstruction(coll, res, svho_model, frame_index=0):
    """The imported collection holds exactly the result's meshes, in the world frame, and the tiny
    model put the "hand" (sphere) and the "object" (box) where the frame has them."""
    fx = svho_model["fixtures"]
    objs = {o.name: o for o in _objects(coll)}
    assert coll["hoi_source"] == "reconstruction"
    assert res.hand is not None and res.object is not None  # this model sees both parts
    hand, obj = objs["hand"], objs["object"]
    for o, part in ((hand, "hand"), (obj, "object")):
        m = res.mesh_w(part)
        assert len(o.data.vertices) == len(m.vertices) > 100
        assert len(o.data.polygons) == len(m.faces)
        assert np.abs(_world_vertices(o) - m.vertices).max() < 1e-6
    assert sorted(o["hoi_view"] for o in objs.values() if o.type == "CAMERA") == ["00", "01"]
    assert np.allclose(np.array(objs["wrist frame (wTh)"].matrix_world), res.wTh, atol=1e-6)
    (sc, _), (bc, _) = fx.shapes_for(frame_index)
    hc, oc = res.hand.vertices.mean(0), res.object.vertices.mean(0)  # hand frame
    assert np.linalg.norm(hc - sc) < 0.03 < np.linalg.norm(hc - bc)
    assert np.linalg.norm(oc - bc) < 0.06 < np.linalg.norm(oc - sc)


def test_reconstruct_frame_folder(registered, svho_model, tmp_path):
    """The panel's Reconstruct with a trained checkpoint: `hoi reconstruct` runs in a child
    process and its result is imported; it equals the CLI's own run on the same input."""
    import bpy

    from hoi_core import result as R

    frame = svho_model["dataset"] / "frames" / "000000"
    s = bpy.context.scene.hoi.reconstruct
    s.method = "SVHO"
    s.source, s.checkpoint, s.frame_dir, s.views = "FRAME", str(svho_model["checkpoint"]), str(frame), "0,1"
    s.out_dir = str(tmp_path / "rec")
    assert bpy.ops.hoi.reconstruct() == {"FINISHED"}
    res = R.read_result(tmp_path / "rec")
    ref = R.read_result(svho_model["reference"])
    for part in ("hand", "object"):
        assert np.array_equal(getattr(res, part).faces, getattr(ref, part).faces)
        assert np.allclose(getattr(res, part).vertices, getattr(ref, part).vertices, atol=1e-6)
    _check_reconstruction(bpy.data.collections[f"HOI {res.id}"], res, svho_model)
    st = bpy.context.window_manager.hoi_job
    assert not st.running and st.progress == 1.0 and st.message == "done"


def test_reconstruct_from_scene_cameras(registered, svho_model, tmp_path):
    """Cameras an artist set up with the photos as backgrounds + an empty at the wrist: the scene
    is written as a temporary frame, reconstructed and imported; the reconstruction equals the one
    from the dataset frame itself (same images, same cameras through Blender and back)."""
    import bpy

    from hoi_core import result as R

    frame = svho_model["dataset"] / "frames" / "000000"
    cams, wrist = artist_cameras(registered, frame, ["00", "01"], wrist_scale=0.05)
    s = bpy.context.scene.hoi.reconstruct
    s.method = "SVHO"
    s.source, s.checkpoint, s.wrist, s.out_dir = "SCENE", str(svho_model["checkpoint"]), wrist, str(tmp_path / "r")
    assert bpy.ops.hoi.reconstruct() == {"FINISHED"}
    res = R.read_result(tmp_path / "r")
    ref = R.read_result(svho_model["reference"])
    assert res.source["views_used"] == "00,01"
    assert not os.path.exists(res.source["frame"])  # the temporary frame folder is gone
    assert np.allclose(res.wTh, ref.wTh, atol=1e-6)
    for v, rv in zip(res.views, ref.views):
        assert (v.width, v.height) == (rv.width, rv.height)
        assert np.abs(v.K - rv.K).max() < 1e-6 and np.abs(v.cTw - rv.cTw).max() < 1e-6  # float32 in Blender
        assert v.image.read_bytes() == rv.image.read_bytes()
    for part in ("hand", "object"):
        assert np.array_equal(getattr(res, part).faces, getattr(ref, part).faces)
        assert np.allclose(getattr(res, part).vertices, getattr(ref, part).vertices, atol=1e-5)
    _check_reconstruction(bpy.data.collections[f"HOI {res.id}"], res, svho_model)


def test_scene_frame_from_imported_result(registered, svho_model, tmp_path):
    """An imported result's cameras and wrist frame are written back as the frame they came from;
    duplicates count once; two wrist frames need a choice; resampled backgrounds."""
    import bpy

    from PIL import Image

    sf = registered.scene_frame
    ctx = bpy.context
    frame = svho_model["dataset"] / "frames" / "000000"
    registered.importer.import_result(str(svho_model["reference"]))
    info = sf.write_frame(ctx, str(tmp_path / "f1"))
    assert info["cameras"] == ["view 00", "view 01"] and info["wrist"] == "wrist frame (wTh)"
    for i, n in enumerate(["00", "01"]):
        a = json.loads((tmp_path / "f1" / "views" / f"{i:02d}" / "camera.json").read_text())
        b = json.loads((frame / "views" / n / "camera.json").read_text())
        assert (a["width"], a["height"]) == (b["width"], b["height"])
        assert np.abs(np.array(a["K"]) - b["K"]).max() < 1e-6 and np.abs(np.array(a["cTw"]) - b["cTw"]).max() < 1e-6
        got = np.asarray(Image.open(tmp_path / "f1" / "views" / f"{i:02d}" / "rgb.png").convert("RGB"))
        assert np.array_equal(got, np.asarray(Image.open(frame / "views" / n / "rgb.png").convert("RGB")))
    assert np.allclose(json.loads((tmp_path / "f1" / "annotations.json").read_text())["hand"]["wTh"], _wTh(frame))

    registered.importer.import_result(str(svho_model["reference"]))  # the same cameras again
    with pytest.raises(sf.SceneFrameError, match="2 wrist frames"):
        sf.write_frame(ctx, str(tmp_path / "f2"))
    assert not (tmp_path / "f2").exists()
    assert len(sf.scene_cameras(ctx)) == 2  # identical cameras count once

    # a camera whose background is a generated image of twice the size (stretched): resampled
    img = bpy.data.images.new("big", 192, 192)
    px = np.zeros((192, 192, 4), np.float32)
    px[..., 0], px[..., 3] = 0.5, 1.0
    px[:96, :, 1] = 1.0  # bottom half green (Blender rows are bottom-up)
    img.pixels.foreach_set(px.ravel())
    cam = bpy.data.objects.new("big cam", bpy.data.cameras.new("big cam"))
    ctx.scene.collection.objects.link(cam)
    cam.location = (0.0, -1.0, 0.8)
    cam.data.background_images.new().image = img
    for o in ctx.scene.objects:
        o.select_set(False)
    cam.select_set(True)  # selected cameras win over the others
    ctx.scene.render.resolution_x = ctx.scene.render.resolution_y = 96
    wrist = bpy.data.objects["wrist frame (wTh)"]
    info = sf.write_frame(ctx, str(tmp_path / "f3"), wrist=wrist)
    assert info["cameras"] == ["big cam"]
    got = np.asarray(Image.open(tmp_path / "f3" / "views" / "00" / "rgb.png").convert("RGB")).astype(int)
    assert got.shape == (96, 96, 3)
    assert np.abs(got[:, :, 0] - 128).max() <= 1 and (got[:47, :, 1] == 0).all() and (got[49:, :, 1] == 255).all()
    ctx.scene.render.resolution_x = 128  # another aspect, background not stretched: refused
    cam.data.background_images[0].frame_method = "FIT"
    with pytest.raises(sf.SceneFrameError, match="192x192.*128x96"):
        sf.write_frame(ctx, str(tmp_path / "f4"), wrist=wrist)
    assert not (tmp_path / "f4").exists()


def test_scene_reconstruct_errors(registered, svho_model, tmp_path):
    import bpy

    s = bpy.context.scene.hoi.reconstruct
    s.method = "SVHO"  # the method that needs the wrist frame
    s.source, s.checkpoint, s.out_dir = "SCENE", str(svho_model["checkpoint"]), str(tmp_path / "r")
    with pytest.raises(RuntimeError, match="no camera with a background image"):
        bpy.ops.hoi.reconstruct()
    frame = svho_model["dataset"] / "frames" / "000000"
    artist_cameras(registered, frame, ["00"])
    bpy.data.objects.remove(bpy.data.objects["my wrist"])
    with pytest.raises(RuntimeError, match="no wrist frame"):
        bpy.ops.hoi.reconstruct()
    assert not (tmp_path / "r").exists() and not bpy.context.window_manager.hoi_job.running


def test_armature_wrist_frame(registered, tmp_path):
    """The hand frame of the built-in model rig is the model's wTh (hoi_core.hand.frames), in
    its imported pose and after turning the whole armature."""
    import bpy
    import mathutils

    from addon_fixtures import make_result
    from hoi_core.hand import frames, numpy_hand

    out, res = make_result(tmp_path)
    coll, _ = registered.importer.import_result(str(out))
    arm = next(o for o in _objects(coll) if o.type == "ARMATURE")
    p = res.hand_params
    want = frames.wTh(numpy_hand.builtin_arrays("right"), np.array(p["global_orient"]), np.array(p["betas"]),
                      np.array(p["transl"]))[0]
    assert np.abs(registered.rig.wrist_frame(arm) - want).max() < 1e-5
    turn = mathutils.Matrix.Rotation(0.7, 4, "Z")
    arm.matrix_world = turn @ arm.matrix_world
    bpy.context.view_layer.update()
    assert np.abs(registered.rig.wrist_frame(arm) - np.array(turn) @ want).max() < 1e-5
    # selecting the hand mesh stands for its armature
    hand = next(o for o in _objects(coll) if o.type == "MESH" and o.parent == arm)
    bpy.context.view_layer.objects.active = hand
    obj, wTh, side = registered.scene_frame.wrist_source(bpy.context)
    assert obj == arm and side == "right" and np.abs(wTh - np.array(turn) @ want).max() < 1e-5


def test_reconstruct_with_textures(registered, svho_model, tmp_path):
    """Bake Textures on: the job runs `hoi reconstruct --texture --texture-size N` and the imported
    hand and object carry their UV maps and an Image Texture feeding the Principled Base Color."""
    import bpy

    from hoi_core import result as R

    frame = svho_model["dataset"] / "frames" / "000000"
    s = bpy.context.scene.hoi.reconstruct
    s.method = "SVHO"
    s.source, s.checkpoint, s.frame_dir, s.views = "FRAME", str(svho_model["checkpoint"]), str(frame), "0,1"
    s.out_dir = str(tmp_path / "rec_tex")
    s.texture, s.texture_size = True, 128
    try:
        assert bpy.ops.hoi.reconstruct() == {"FINISHED"}
    finally:
        s.texture = False
    res = R.read_result(tmp_path / "rec_tex")
    coll = bpy.data.collections[f"HOI {res.id}"]
    objs = {o.name: o for o in _objects(coll)}
    for part in ("hand", "object"):
        tex = getattr(res, f"{part}_texture")
        assert tex is not None and tex.is_file() and getattr(res, part).uv is not None
        o = objs[part]
        assert o.data.uv_layers.active is not None
        nt = o.active_material.node_tree
        bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
        link = bsdf.inputs["Base Color"].links[0]
        assert link.from_node.type == "TEX_IMAGE"
        assert tuple(link.from_node.image.size) == (128, 128)
        assert os.path.samefile(bpy.path.abspath(link.from_node.image.filepath), tex)
