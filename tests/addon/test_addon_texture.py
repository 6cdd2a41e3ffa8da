"""Result format v2 in the add-on: parts with ``uv`` are built welded (one vertex per index of the
unsplit mesh, so the built-in model rig still skins the hand) with the UVs per face corner in the
UV map ``UVMap``; a part's texture feeds its Principled BSDF's Base Color through an Image Texture
node. Version-1 parts keep their vertex-colour material and have no UV map."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from addon_fixtures import evaluated_world_vertices, make_result


SIZE = 64


def _texture(seed: int) -> np.ndarray:
    """(SIZE, SIZE, 3) uint8 whose rows and columns all differ (row 0 = top = v 1)."""
    y, x = np.mgrid[0:SIZE, 0:SIZE]
    return np.stack([x * 4, y * 4, np.full_like(x, 40 * seed + 30)], axis=-1).astype(np.uint8)


def make_textured(tmp, *, params=True, name="tex"):
    """make_result's hand and box, unwrapped with xatlas (split at seams, uv + vmap) and given a
    texture each, written as a version-2 folder; returns (folder, Result read back)."""
    from hoi_core import result as R
    from hoi_core.texture.atlas import unwrap

    _, res = make_result(tmp, params=params, name=f"{name}_v1")
    res.id = name
    res.hand = unwrap(res.hand, size=SIZE)
    res.object = unwrap(res.object, size=SIZE)
    res.per_view = [R.PerView("00", hand=res.hand)]
    res.hand_texture, res.object_texture = _texture(1), _texture(2)
    res.object_material = {"roughness": 0.25, "metallic": 0.5}
    out = R.write_result(res, Path(tmp) / name)
    return out, R.read_result(out)


def _objects(coll):
    hand = next(o for o in coll.objects if o.type == "MESH" and o.get("hoi_part") == "hand")
    obj = next(o for o in coll.objects if o.type == "MESH" and o.get("hoi_part") == "object")
    return hand, obj


def _check_uv_mesh(obj, npz):
    """``obj``'s mesh is the welded form of the npz mesh, with its UVs per face corner."""
    z = np.load(npz)
    faces, uv, vmap = z["faces"], z["uv"], z["vmap"]
    n_welded = int(vmap.max()) + 1
    assert n_welded < len(z["vertices"])  # the fixture really is split at seams
    me = obj.data
    assert len(me.vertices) == n_welded
    assert len(me.polygons) == len(faces)
    pv = np.empty(3 * len(me.polygons), np.int32)
    me.polygons.foreach_get("vertices", pv)
    np.testing.assert_array_equal(pv.reshape(-1, 3), vmap[faces])
    assert [layer.name for layer in me.uv_layers] == ["UVMap"]
    loop_uv = np.empty(2 * len(me.loops), np.float32)
    me.uv_layers["UVMap"].data.foreach_get("uv", loop_uv)
    loop_v = np.empty(len(me.loops), np.int32)
    me.loops.foreach_get("vertex_index", loop_v)
    # loop 3 f + c is corner c of face f: welded vertex vmap[faces[f, c]], uv of the split vertex
    np.testing.assert_array_equal(loop_v, vmap[faces].ravel())
    np.testing.assert_allclose(loop_uv.reshape(-1, 2), uv[faces].reshape(-1, 2), atol=1e-7)
    # one connected surface: no two vertices at the same place (the seams are welded)
    co = np.empty(3 * len(me.vertices))
    me.vertices.foreach_get("co", co)
    assert len(np.unique(np.round(co.reshape(-1, 3), 7), axis=0)) == n_welded


def _texture_nodes(obj):
    mat = obj.active_material
    assert mat is not None and mat.node_tree is not None
    nt = mat.node_tree
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    tex = [n for n in nt.nodes if n.type == "TEX_IMAGE"]
    assert len(tex) == 1
    return nt, bsdf, tex[0]


def _check_texture(bpy, obj, png: Path, expected: np.ndarray):
    nt, bsdf, tex = _texture_nodes(obj)
    img = tex.image
    assert img is not None
    assert Path(bpy.path.abspath(img.filepath)).resolve() == png.resolve()
    assert img.packed_file is None  # referenced: the result folder's PNG
    assert img.colorspace_settings.name == "sRGB"
    assert tuple(img.size) == (SIZE, SIZE)
    # the Image Texture's colour drives the BSDF's Base Color, read through the UV map "UVMap"
    base = bsdf.inputs["Base Color"]
    assert base.is_linked and base.links[0].from_node == tex and base.links[0].from_socket.name == "Color"
    vec = tex.inputs["Vector"]
    assert vec.is_linked and vec.links[0].from_node.type == "UVMAP"
    assert vec.links[0].from_node.uv_map == "UVMap"
    # the image holds the part's texture (Blender's rows go bottom-up: row 0 = v 0 = PNG's last row)
    px = np.empty(SIZE * SIZE * 4, np.float32)
    img.pixels.foreach_get(px)
    px = np.rint(px.reshape(SIZE, SIZE, 4)[..., :3] * 255).astype(np.uint8)
    np.testing.assert_array_equal(px, expected[::-1])
    return nt, bsdf, tex


def test_textured_result_imports_uv_and_texture(registered, tmp_path):
    import bpy

    out, res = make_textured(tmp_path)
    assert bpy.ops.import_scene.hoi_result(filepath=str(out / "result.json")) == {"FINISHED"}
    coll = bpy.data.collections["HOI tex"]
    hand, obj = _objects(coll)
    for part, o in (("hand", hand), ("object", obj)):
        _check_uv_mesh(o, out / "meshes" / f"{part}_w.npz")
        # world placement unchanged: the welded stored world mesh
        np.testing.assert_allclose(evaluated_world_vertices(bpy, o), res.mesh_w(part).welded().vertices,
                                   atol=1e-4)
    _check_texture(bpy, hand, out / "textures" / "hand.png", _texture(1))
    _, obsdf, otex = _check_texture(bpy, obj, out / "textures" / "object.png", _texture(2))
    # the material's other settings still come from result.json's material
    assert obsdf.inputs["Roughness"].default_value == pytest.approx(0.25)
    assert obsdf.inputs["Metallic"].default_value == pytest.approx(0.5)
    _, hbsdf, htex = _texture_nodes(hand)
    assert hbsdf.inputs["Roughness"].default_value == pytest.approx(0.5)
    assert htex.image.name == "tex hand texture" and otex.image.name == "tex object texture"
    # the hand's vertex colours are still there (welded), though the texture drives the colour
    assert hand.data.color_attributes.get("Col") is not None
    # per-view meshes are welded too
    pv = next(o for o in coll.all_objects if o.name == "hand (view 00)")
    _check_uv_mesh(pv, out / "per_view" / "00" / "hand_h.npz")


def test_textured_hand_keeps_the_model_rig(registered, tmp_path):
    import bpy
    from hoi_core.hand import JOINT_NAMES, numpy_hand

    out, res = make_textured(tmp_path)
    # welding gives back the built-in model's vertices (3002) in their order
    n_model = len(numpy_hand.builtin_arrays("right")["template"])
    assert len(res.hand.welded().vertices) == n_model < len(res.hand.vertices)
    coll, messages = registered.importer.import_result(str(out))
    assert "hand rigged with the built-in model's weights" in messages
    arm = next(o for o in coll.objects if o.type == "ARMATURE")
    assert arm["hoi_rig"] == "model"
    hand, _ = _objects(coll)
    assert hand.parent == arm and hand.modifiers["Armature"].object == arm
    assert {vg.name for vg in hand.vertex_groups} == set(JOINT_NAMES)
    _check_uv_mesh(hand, out / "meshes" / "hand_w.npz")
    # the skinned, posed hand equals the stored (welded) world mesh
    hv = evaluated_world_vertices(bpy, hand)
    assert np.abs(hv - res.mesh_w("hand").welded().vertices).max() < 1e-4
    _check_texture(bpy, hand, out / "textures" / "hand.png", _texture(1))
    # re-posing through the armature moves the welded surface as one piece
    bpy.context.view_layer.objects.active = arm
    assert bpy.ops.hoi.pose_hand(pose="fist") == {"FINISHED"}
    moved = evaluated_world_vertices(bpy, hand)
    assert np.abs(moved - hv).max() > 0.01


def test_textured_hand_without_parameters_gets_the_joints_rig(registered, tmp_path):
    import bpy

    out, res = make_textured(tmp_path, params=False, name="texjoints")
    coll, messages = registered.importer.import_result(str(out))
    arm = next(o for o in coll.objects if o.type == "ARMATURE")
    assert arm["hoi_rig"] == "joints"
    hand, _ = _objects(coll)
    _check_uv_mesh(hand, out / "meshes" / "hand_w.npz")
    assert all(len(v.groups) >= 1 for v in hand.data.vertices)
    assert np.abs(evaluated_world_vertices(bpy, hand) - res.mesh_w("hand").welded().vertices).max() < 1e-5


def test_textured_save_and_reload(registered, tmp_path):
    import bpy

    out, _ = make_textured(tmp_path)
    assert bpy.ops.import_scene.hoi_result(filepath=str(out)) == {"FINISHED"}
    blend = tmp_path / "scene.blend"
    bpy.ops.wm.save_as_mainfile(filepath=str(blend))
    bpy.ops.wm.read_factory_settings(use_empty=True)
    bpy.ops.wm.open_mainfile(filepath=str(blend))
    hand, obj = _objects(bpy.data.collections["HOI tex"])
    _check_uv_mesh(hand, out / "meshes" / "hand_w.npz")
    _check_uv_mesh(obj, out / "meshes" / "object_w.npz")
    _check_texture(bpy, obj, out / "textures" / "object.png", _texture(2))


def test_in_memory_result_with_array_texture(registered, tmp_path):
    """An unwritten Result (textures as arrays) gets packed images with the rows flipped."""
    import bpy

    out, _ = make_textured(tmp_path, name="mem")
    R = registered.core.result()  # the vendored module: import_result checks for its Result class
    res = R.read_result(out)
    res.hand_texture, res.object_texture = _texture(1), _texture(2)
    res.path = None
    coll, _ = registered.importer.import_result(R.validate(res))
    hand, obj = _objects(coll)
    for o, expected in ((hand, _texture(1)), (obj, _texture(2))):
        _, _, tex = _texture_nodes(o)
        img = tex.image
        assert img.packed_file is not None and img.colorspace_settings.name == "sRGB"
        px = np.empty(SIZE * SIZE * 4, np.float32)
        img.pixels.foreach_get(px)
        px = np.rint(px.reshape(SIZE, SIZE, 4)[..., :3] * 255).astype(np.uint8)
        np.testing.assert_array_equal(px, expected[::-1])
    assert len(hand.data.vertices) == len(res.hand.welded().vertices)
    assert hand.data.uv_layers.get("UVMap") is not None
    assert bpy.data.images.get("mem object texture") is not None


def test_version1_parts_have_no_uv_and_keep_vertex_colours(registered, result_dir):
    import bpy

    out, res = result_dir
    coll, _ = registered.importer.import_result(str(out))
    hand, obj = _objects(coll)
    assert len(hand.data.vertices) == len(res.hand.vertices)
    for o in (hand, obj):
        assert len(o.data.uv_layers) == 0
        assert not [n for n in o.active_material.node_tree.nodes if n.type == "TEX_IMAGE"]
    nt = hand.active_material.node_tree
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    link = bsdf.inputs["Base Color"].links[0]
    assert link.from_node.type == "VERTEX_COLOR" and link.from_node.layer_name == "Col"
    assert not next(n for n in obj.active_material.node_tree.nodes
                    if n.type == "BSDF_PRINCIPLED").inputs["Base Color"].is_linked
    assert not [i for i in bpy.data.images if i.name.endswith(" texture")]


def test_failure_midway_removes_the_texture_images(registered, tmp_path, monkeypatch):
    import bpy

    out, _ = make_textured(tmp_path)
    addon = __import__("hoi_toolkit")

    def boom(*a, **k):
        raise RuntimeError("camera failure")

    monkeypatch.setattr(addon.camera, "apply_to_camera", boom)
    before = (sorted(i.name for i in bpy.data.images), len(bpy.data.materials), len(bpy.data.meshes))
    with pytest.raises(RuntimeError, match="camera failure"):
        bpy.ops.import_scene.hoi_result(filepath=str(out))
    assert (sorted(i.name for i in bpy.data.images), len(bpy.data.materials), len(bpy.data.meshes)) == before


def test_glb_export_lands_in_blender_where_hoi_put_it(tmp_path):
    """`hoi result export` → Blender's own glTF importer: each part comes in at its world-frame
    vertices (the Y-up turn undone), with its UVs per corner and the texture feeding Base Color."""
    import bpy

    from hoi_core.texture.export import write_glb

    _, res = make_textured(tmp_path, name="glb")
    glb = tmp_path / "scene.glb"
    write_glb(res, glb)
    before = set(bpy.data.objects)
    assert bpy.ops.import_scene.gltf(filepath=str(glb)) == {"FINISHED"}
    new = {o.name: o for o in bpy.data.objects if o not in before}
    try:
        assert set(new) == {"hand", "object"}
        for part, o in new.items():
            m = res.mesh_w(part)
            v = evaluated_world_vertices(bpy, o)
            assert len(v) == len(m.vertices)
            np.testing.assert_allclose(v, m.vertices, atol=1e-6)
            loops = np.empty(len(o.data.loops), np.int64)
            o.data.loops.foreach_get("vertex_index", loops)
            uv = np.empty(2 * len(o.data.loops))
            o.data.uv_layers.active.data.foreach_get("uv", uv)
            np.testing.assert_allclose(uv.reshape(-1, 2), m.uv[loops], atol=1e-6)
            bsdf = next(n for n in o.active_material.node_tree.nodes if n.type == "BSDF_PRINCIPLED")
            img = bsdf.inputs["Base Color"].links[0].from_node.image
            assert tuple(img.size) == (SIZE, SIZE)
    finally:
        for o in new.values():
            bpy.data.objects.remove(o, do_unlink=True)


def test_unreadable_texture_and_view_image_are_reported_not_rendered_magenta(registered, tmp_path):
    """A texture or view image Blender cannot decode (here: 100 random bytes) would come in as a
    0×0 image that renders magenta: the import goes on without it and says which file."""
    import bpy

    out, _ = make_textured(tmp_path, name="broken")
    rng = np.random.default_rng(0)
    (out / "textures" / "object.png").write_bytes(rng.bytes(100))
    view_png = sorted((out / "views").glob("*.png"))[0]
    view_png.write_bytes(rng.bytes(100))
    n_images = len(bpy.data.images)
    coll, messages = registered.importer.import_result(str(out))
    text = "\n".join(messages)
    assert "object.png cannot be read" in text and f"{view_png} cannot be read" in text
    hand, obj = _objects(coll)
    assert not any(n.type == "TEX_IMAGE" for n in obj.active_material.node_tree.nodes)
    assert any(n.type == "TEX_IMAGE" for n in hand.active_material.node_tree.nodes)   # the good one stays
    assert all(tuple(im.size) != (0, 0) for im in bpy.data.images)                    # no 0×0 leftovers
    assert len(bpy.data.images) == n_images + len(list((out / "views").glob("*.png"))) - 1 + 1
