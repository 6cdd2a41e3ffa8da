"""Result folder -> one Blender collection (docs/addon.md, docs/result-format.md).

:func:`import_result` reads and validates the result *before* touching the scene, then builds
everything into a new collection; on any exception every data-block it created is removed again,
so a failed import leaves the file as it was. Units are metres; everything is placed in the world
frame (the meshes' ``*_w`` form; per-view reconstructions, stored in the hand frame, get ``wTh``
as their object matrix).

Version-2 parts with ``uv`` are built from the *welded* mesh (``Mesh.welded``: one vertex per
index of the unsplit mesh, so the hand stays one connected surface that the model rig can skin)
with the UVs per face corner in the UV map ``UVMap``; a part with a texture gets an Image Texture
node (the PNG inside the result folder, referenced, sRGB) feeding the Principled BSDF's Base Color.
"""
from __future__ import annotations

import os

import bpy
import mathutils
import numpy as np

from . import camera, core, rig

SKIN = (0.80, 0.52, 0.40)
OBJECT = (0.35, 0.55, 0.80)
PER_VIEW_ALPHA = 0.35
UV_LAYER = "UVMap"


class _Created:
    """Every data-block an import makes, so a failure can remove them all."""

    def __init__(self):
        self.items = []

    def add(self, idblock):
        self.items.append(idblock)
        return idblock

    def remove_all(self):
        for idb in reversed(self.items):
            try:
                coll = getattr(bpy.data, _COLLECTION_OF[type(idb).__name__])
                coll.remove(idb)
            except (ReferenceError, KeyError, RuntimeError):
                pass
        self.items.clear()


_COLLECTION_OF = {
    "Object": "objects", "Mesh": "meshes", "Material": "materials", "Armature": "armatures",
    "Camera": "cameras", "Image": "images", "Collection": "collections",
}


def mesh_data(name: str, vertices, faces, colors=None, created: _Created | None = None,
              loop_uv=None) -> bpy.types.Mesh:
    """A Blender mesh from numpy arrays (foreach_set; vertex colours as a POINT byte attribute).
    ``loop_uv`` (3F,2) (optional): the UV of each face corner, face by face, as the UV map
    ``UVMap`` (loop ``3 f + c`` is corner ``c`` of face ``f``)."""
    v = np.asarray(vertices, dtype=np.float32).reshape(-1, 3)
    f = np.asarray(faces, dtype=np.int32).reshape(-1, 3)
    me = bpy.data.meshes.new(name)
    if created is not None:
        created.add(me)
    me.vertices.add(len(v))
    me.vertices.foreach_set("co", v.ravel())
    me.loops.add(3 * len(f))
    me.polygons.add(len(f))
    me.polygons.foreach_set("loop_start", np.arange(0, 3 * len(f), 3, dtype=np.int32))
    me.polygons.foreach_set("vertices", f.ravel())
    me.update(calc_edges=True)
    if len(f):
        me.shade_smooth()
    if loop_uv is not None:
        uv = np.asarray(loop_uv, dtype=np.float32).reshape(-1, 2)
        if len(uv) != 3 * len(f):
            raise ValueError(f"{name}: {len(uv)} loop UVs for {len(f)} triangles")
        layer = me.uv_layers.new(name=UV_LAYER)
        layer.data.foreach_set("uv", uv.ravel())
        me.uv_layers.active = layer
    if colors is not None:
        c = np.asarray(colors, dtype=np.float32) / 255.0
        if c.shape[1] == 3:
            c = np.concatenate([c, np.ones((len(c), 1), np.float32)], axis=1)
        attr = me.color_attributes.new("Col", "BYTE_COLOR", "POINT")
        attr.data.foreach_set("color_srgb", c.ravel())
        me.color_attributes.active_color = attr
    return me


def blender_arrays(m):
    """``(vertices, faces, colors, loop_uv)`` to build a result mesh in Blender: as stored when it
    has no ``uv``; else welded at its UV seams (``Mesh.welded``) with the UVs per face corner
    (corner ``c`` of face ``f`` gets ``uv[faces[f, c]]`` of the split mesh; the welded faces are
    ``vmap[faces]``, in the same order)."""
    if m.uv is None:
        return m.vertices, m.faces, m.colors, None
    loop_uv = m.uv[m.faces].reshape(-1, 2)
    w = m.welded()
    return w.vertices, w.faces, w.colors, loop_uv


def load_image(path, created: _Created):
    """``bpy.data.images.load`` that returns None for a file Blender cannot decode: it does not
    raise for a corrupt or truncated picture but makes a 0×0 image that renders magenta (reading
    ``size`` decodes the file). A failed image it made is removed again."""
    before = set(bpy.data.images)
    img = bpy.data.images.load(os.path.abspath(str(path)), check_existing=True)
    new = img not in before
    if tuple(img.size) == (0, 0) or not img.has_data:
        if new:
            bpy.data.images.remove(img)
        return None
    if new:
        created.add(img)
    return img


def texture_image(name: str, texture, created: _Created) -> bpy.types.Image | None:
    """A part's colour texture as an image data-block named ``name``: a PNG path is loaded and
    referenced (an image already loaded from that file is reused); an (H,W,3|4) uint8 array (an
    unwritten Result; row 0 = top) becomes a packed image. Colour space sRGB. None when Blender
    cannot decode the file (:func:`load_image`)."""
    if isinstance(texture, np.ndarray):
        a = np.asarray(texture, dtype=np.uint8)
        h, w, c = a.shape
        img = created.add(bpy.data.images.new(name, w, h, alpha=c == 4))
        px = a[::-1].astype(np.float32) / 255.0  # Blender's pixel rows go bottom-up
        if c == 3:
            px = np.concatenate([px, np.ones((h, w, 1), np.float32)], axis=2)
        img.pixels.foreach_set(px.ravel())
        img.pack()
    else:
        before = set(bpy.data.images)
        img = load_image(texture, created)
        if img is None:
            return None
        if img not in before:
            img.name = name
    img.colorspace_settings.name = "sRGB"
    return img


def make_material(name: str, spec: dict | None, default_color, use_vertex_colors: bool,
                  created: _Created, alpha: float = 1.0, image: bpy.types.Image | None = None) -> bpy.types.Material:
    """A Principled BSDF material (base colour linear RGB), vertex colours wired in if asked.

    With ``image`` (a colour texture) the Base Color comes from an Image Texture node reading it
    through the UV map ``UVMap`` instead (the node is the active one, so Solid mode's *Texture*
    colour and Texture Paint show it); roughness and metallic still come from ``spec``."""
    spec = spec or {}
    mat = created.add(bpy.data.materials.new(name))
    if mat.node_tree is None:  # Blender < 5.0 creates the node tree on demand
        mat.use_nodes = True
    nt = mat.node_tree
    bsdf = next(n for n in nt.nodes if n.type == "BSDF_PRINCIPLED")
    color = list(spec.get("base_color", default_color))
    bsdf.inputs["Base Color"].default_value = (*color, 1.0)
    bsdf.inputs["Roughness"].default_value = float(spec.get("roughness", 0.6))
    bsdf.inputs["Metallic"].default_value = float(spec.get("metallic", 0.0))
    mat.diffuse_color = (*color, alpha)  # solid-mode viewport colour
    if alpha < 1.0:
        bsdf.inputs["Alpha"].default_value = alpha
    if image is not None:
        tex = nt.nodes.new("ShaderNodeTexImage")
        tex.name = tex.label = "Base Color Texture"
        tex.image = image
        tex.interpolation = "Linear"
        tex.extension = "EXTEND"  # an atlas: no wrap-around at the texture's borders
        tex.location = (bsdf.location.x - 320, bsdf.location.y)
        uvn = nt.nodes.new("ShaderNodeUVMap")
        uvn.uv_map = UV_LAYER
        uvn.location = (tex.location.x - 220, tex.location.y - 120)
        nt.links.new(uvn.outputs["UV"], tex.inputs["Vector"])
        nt.links.new(tex.outputs["Color"], bsdf.inputs["Base Color"])
        nt.nodes.active = tex
    elif use_vertex_colors:
        node = nt.nodes.new("ShaderNodeVertexColor")
        node.layer_name = "Col"
        node.location = (bsdf.location.x - 300, bsdf.location.y)
        nt.links.new(node.outputs["Color"], bsdf.inputs["Base Color"])
    return mat


def _object(name, data, collection, created, part=None):
    obj = created.add(bpy.data.objects.new(name, data))
    collection.objects.link(obj)
    if part:
        obj["hoi_part"] = part
    return obj


def _can_use_model_rig(res) -> str | None:
    """None when the built-in model reproduces the stored hand mesh, else the reason why not."""
    p = res.hand_params
    if p is None:
        return "no hand parameters"
    if p.get("model") != "builtin":
        return f"hand model {p.get('model')!r} is not the built-in one"
    if core.numpy_hand() is None:
        return "hoi_core.hand.numpy_hand is not available"
    try:
        v, _ = rig.model_posed(res.side, p["global_orient"], p["hand_pose"], p["betas"], p["transl"])
    except Exception as e:  # a broken model must not break the import: fall back to joints
        return f"hand model failed ({type(e).__name__}: {e})"
    mw = res.mesh_w("hand").welded().vertices  # the model's topology: seams (uv) welded again
    if v.shape != mw.shape:
        return f"stored hand mesh has {len(mw)} vertices, the model {len(v)}"
    dev = float(np.abs(v - mw).max())
    if dev > 1e-3:
        return f"stored hand mesh differs from the model by {dev * 1000:.1f} mm"
    return None


def import_result(path, context=None, *, set_resolution: bool = True, rig_hand: bool = True,
                  show_per_view: bool = False, created: _Created | None = None):
    """Import a result into ``context.scene``: ``path`` is a result folder, its ``result.json``
    or an already validated ``hoi_core.result.Result``.

    Returns ``(collection, messages)`` where messages are informational strings (e.g. which rig
    was built). Raises ``hoi_core.result.ResultError`` for a malformed result (scene untouched)
    and re-raises any other failure after removing what it created. ``created`` (optional)
    collects the data-blocks made, so a caller importing several results can undo them all.
    """
    context = context or bpy.context
    R = core.result()
    res = path if isinstance(path, R.Result) else R.read_result(path)  # validated before any change
    created = _Created() if created is None else created
    scene = context.scene
    messages = []
    if context.object is not None and context.object.mode != "OBJECT":
        bpy.ops.object.mode_set(mode="OBJECT")
    old_render = (scene.render.resolution_x, scene.render.resolution_y, scene.render.resolution_percentage,
                  scene.render.pixel_aspect_x, scene.render.pixel_aspect_y)
    old_active = context.view_layer.objects.active
    try:
        coll = created.add(bpy.data.collections.new(f"HOI {res.id}"))
        scene.collection.children.link(coll)
        coll["hoi_result"] = os.path.abspath(str(res.path)) if res.path is not None else ""
        coll["hoi_result_id"] = res.id
        coll["hoi_source"] = str(res.source.get("kind", ""))
        wTh = mathutils.Matrix(res.wTh.tolist())

        def mesh_obj(name, vertices, faces, colors=None, part=None, material=None, loop_uv=None):
            me = mesh_data(name, vertices, faces, colors, created, loop_uv)
            if material is not None:
                me.materials.append(material)
            return _object(name, me, coll, created, part)

        def part_material(part, spec, default_color, mesh):
            tex = getattr(res, f"{part}_texture", None)
            image = None if tex is None else texture_image(f"{res.id} {part} texture", tex, created)
            if tex is not None and image is None:
                messages.append(f"{part}: texture {tex} cannot be read (corrupt or not an image); "
                                "imported with its material colour")
            return make_material(f"{res.id} {part}", spec, default_color, mesh.colors is not None, created,
                                 image=image)

        if res.hand is not None:
            hmat = part_material("hand", res.hand_material, SKIN, res.hand)
            hv, hf, hcol, huv = blender_arrays(res.mesh_w("hand"))
            reason = _can_use_model_rig(res) if rig_hand else "rig disabled"
            if reason is None:
                p = res.hand_params

                def factory(name, v, f):
                    # with uv the welded faces index the model's vertices (checked by
                    # _can_use_model_rig) and match the loop UVs face by face
                    return mesh_obj(name, v, f if huv is None else hf, hcol, "hand", hmat, huv)

                arm, hobj = rig.hand_from_model(context, coll, factory, "hand", res.side,
                                                p["global_orient"], p["hand_pose"], p["betas"], p["transl"],
                                                track=created.add)
                messages.append("hand rigged with the built-in model's weights")
            else:
                hobj = mesh_obj("hand", hv, hf, hcol, "hand", hmat, huv)
                if rig_hand and res.joints_w is not None:
                    rig.rig_from_joints(context, coll, hobj, "hand rig", res.joints_w, track=created.add)
                    messages.append(f"hand rigged from the stored joints ({reason})")
                else:
                    messages.append(f"hand imported without a rig ({reason}; no joints stored)"
                                    if rig_hand else "hand imported without a rig")
            hobj["hoi_side"] = res.side
        if res.object is not None:
            omat = part_material("object", res.object_material, OBJECT, res.object)
            ov, of, ocol, ouv = blender_arrays(res.mesh_w("object"))
            oobj = mesh_obj("object", ov, of, ocol, "object", omat, ouv)
            if res.object_category:
                oobj["hoi_category"] = res.object_category
            if res.object_id:
                oobj["hoi_object_id"] = res.object_id

        wrist = _object("wrist frame (wTh)", None, coll, created, "wTh")
        wrist.empty_display_type = "ARROWS"
        wrist.empty_display_size = 0.04
        wrist.matrix_world = wTh

        if res.views:
            ccoll = created.add(bpy.data.collections.new(f"{res.id} cameras"))
            coll.children.link(ccoll)
            for i, v in enumerate(res.views):
                cam = created.add(bpy.data.cameras.new(f"view {v.name}"))
                cam.clip_start, cam.clip_end = 0.01, 100.0
                cobj = _object(f"view {v.name}", cam, ccoll, created, "camera")
                camera.apply_to_camera(cobj, scene, v.K, v.cTw, v.width, v.height,
                                       set_resolution=set_resolution and i == 0)
                cobj["hoi_view"] = v.name
                img = load_image(v.image, created) if v.image is not None else None
                if v.image is not None and img is None:
                    messages.append(f"view {v.name}: {v.image} cannot be read (corrupt or not an image); "
                                    "camera imported without its background")
                if img is not None:
                    cam.show_background_images = True
                    bg = cam.background_images.new()
                    bg.image = img
                    bg.alpha = 1.0
                    bg.frame_method = "STRETCH"
                    bg.display_depth = "BACK"
            if scene.camera is None:
                scene.camera = next(o for o in ccoll.objects)

        if res.per_view:
            pcoll = created.add(bpy.data.collections.new(f"{res.id} per-view"))
            coll.children.link(pcoll)
            mats = {}
            for pv in res.per_view:
                for part in ("hand", "object"):
                    m = getattr(pv, part)
                    if m is None:
                        continue
                    if part not in mats:
                        mats[part] = make_material(f"{res.id} per-view {part}", None,
                                                   SKIN if part == "hand" else OBJECT, False, created,
                                                   alpha=PER_VIEW_ALPHA)
                    pv_v, pv_f, pv_c, pv_uv = blender_arrays(m)
                    me = mesh_data(f"{part} (view {pv.view})", pv_v, pv_f, pv_c, created, pv_uv)
                    me.materials.append(mats[part])
                    o = _object(f"{part} (view {pv.view})", me, pcoll, created, part)
                    o.matrix_basis = wTh  # persisted (matrix_world is derived)
                    o["hoi_view"] = pv.view
                    o.hide_render = True
            if not show_per_view:
                lc = _find_layer_collection(context.view_layer.layer_collection, pcoll)
                if lc is not None:
                    lc.exclude = True
        context.view_layer.update()
    except BaseException:
        created.remove_all()
        r = scene.render
        (r.resolution_x, r.resolution_y, r.resolution_percentage, r.pixel_aspect_x, r.pixel_aspect_y) = old_render
        try:
            context.view_layer.objects.active = old_active
        except ReferenceError:
            pass
        raise
    return coll, messages


def _find_layer_collection(lc, coll):
    if lc.collection == coll:
        return lc
    for child in lc.children:
        found = _find_layer_collection(child, coll)
        if found is not None:
            return found
    return None
