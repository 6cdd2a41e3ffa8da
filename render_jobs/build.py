"""SceneSpec → bpy scene (meshes, materials, table, distractors, lights, world, cameras).

Runs inside Blender (or the bpy module) with bpy, numpy and the standard library only. The scene
must be empty (``compat.reset_scene()``) before :func:`build_scene`.

Object ``pass_index`` values are the dataset's instance ids (hoi_core/data/format.py
``instance_table``): hand 1, target object 2, table 3, distractor k 4 + k; background 0. The
writer maps them to the class labels of mask.png.

Shading: hand and objects are smooth-shaded with edges sharper than ``SHARP_ANGLE_DEG`` split
(boxes stay boxes); the table is flat. Textures are procedural nodes, or image files: a texture
``"skimage:<name>"`` is looked up as ``<name>.png`` in the texture folders the caller passes
(``DIR/textures`` of a planned job). Nothing here displaces or bumps the surface, so the Normal pass
is the geometric shading normal.
"""
from __future__ import annotations

import math
import os

import numpy as np

from hoi_core.data import format as fmt   # standard library only
from render_jobs import compat

SHARP_ANGLE_DEG = 30.0
CLIP_START, CLIP_END = 0.005, 100.0


class BuildError(ValueError):
    """A scene that cannot be built (missing mesh or texture file, a picture Blender cannot read,
    bad mesh arrays)."""


# ------------------------------------------------------------------------------------- meshes
def load_mesh(path: str) -> dict:
    """Read a mesh .npz (vertices (N,3), faces (F,3), optional uv (N,2)) and check it."""
    if not os.path.isfile(path):
        raise BuildError(f"mesh file not found: {path}")
    with np.load(path) as z:
        if "vertices" not in z or "faces" not in z:
            raise BuildError(f"{path}: needs arrays 'vertices' and 'faces'")
        v = np.asarray(z["vertices"], dtype=np.float64)
        f = np.asarray(z["faces"], dtype=np.int64)
        uv = np.asarray(z["uv"], dtype=np.float64) if "uv" in z else None
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise BuildError(f"{path}: vertices must be (N,3) and faces (F,3), got {v.shape}, {f.shape}")
    if not np.isfinite(v).all():
        raise BuildError(f"{path}: vertices contain NaN or infinity")
    if f.min() < 0 or f.max() >= len(v):
        raise BuildError(f"{path}: face index out of range [0, {len(v)})")
    if uv is not None and uv.shape != (len(v), 2):
        raise BuildError(f"{path}: uv must be ({len(v)}, 2), got {uv.shape}")
    return {"vertices": v, "faces": f, "uv": uv}


def sharp_edge_keys(vertices: np.ndarray, faces: np.ndarray, angle_deg: float) -> np.ndarray:
    """Keys (i * N + j, i < j) of edges whose two faces meet at more than ``angle_deg``,
    plus boundary and non-manifold edges' keys are not included."""
    n = len(vertices)
    fn = np.cross(vertices[faces[:, 1]] - vertices[faces[:, 0]], vertices[faces[:, 2]] - vertices[faces[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-30)
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    fid = np.tile(np.arange(len(faces)), 3)
    key = np.minimum(e[:, 0], e[:, 1]) * n + np.maximum(e[:, 0], e[:, 1])
    order = np.argsort(key, kind="stable")
    key, fid = key[order], fid[order]
    same = key[1:] == key[:-1]
    a, b = fid[:-1][same], fid[1:][same]
    cos = np.einsum("ij,ij->i", fn[a], fn[b])
    return np.unique(key[:-1][same][cos < math.cos(math.radians(angle_deg))])


def mesh_object(name: str, mesh: dict, matrix_world, material, pass_index: int,
                smooth: bool = True):
    import bpy
    import mathutils

    v, f, uv = mesh["vertices"], mesh["faces"], mesh["uv"]
    me = bpy.data.meshes.new(name)
    me.vertices.add(len(v))
    me.vertices.foreach_set("co", v.astype(np.float32).ravel())
    me.loops.add(f.size)
    me.loops.foreach_set("vertex_index", f.astype(np.int32).ravel())
    me.polygons.add(len(f))
    me.polygons.foreach_set("loop_start", np.arange(0, f.size, 3, dtype=np.int32))
    if hasattr(me.polygons[0], "loop_total") and not me.polygons[0].is_property_readonly("loop_total"):
        me.polygons.foreach_set("loop_total", np.full(len(f), 3, dtype=np.int32))
    me.update(calc_edges=True)
    if uv is not None:
        layer = me.uv_layers.new(name="UVMap")
        layer.data.foreach_set("uv", uv[f].astype(np.float32).ravel())
    me.polygons.foreach_set("use_smooth", np.full(len(f), bool(smooth)))
    if smooth:
        sharp = sharp_edge_keys(v, f, SHARP_ANGLE_DEG)
        if len(sharp):
            ev = np.empty(len(me.edges) * 2, dtype=np.int64)
            me.edges.foreach_get("vertices", ev)
            ev = ev.reshape(-1, 2)
            keys = np.minimum(ev[:, 0], ev[:, 1]) * len(v) + np.maximum(ev[:, 0], ev[:, 1])
            compat.set_sharp_edges(me, np.isin(keys, sharp))
    me.update()
    me.materials.append(material)
    ob = bpy.data.objects.new(name, me)
    ob.matrix_world = mathutils.Matrix(np.asarray(matrix_world, dtype=np.float64).tolist())
    ob.pass_index = int(pass_index)
    bpy.context.scene.collection.objects.link(ob)
    return ob


def plane_mesh(size_x: float, size_y: float) -> dict:
    hx, hy = size_x / 2.0, size_y / 2.0
    v = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], dtype=np.float64)
    f = np.array([[0, 1, 2], [0, 2, 3]], dtype=np.int64)
    uv = np.array([[0, 0], [1, 0], [1, 1], [0, 1]], dtype=np.float64)
    return {"vertices": v, "faces": f, "uv": uv}


# ------------------------------------------------------------------------------------- materials
def resolve_image(ref: str, texture_dirs) -> str:
    """Path of the image file of a texture reference ``skimage:<name>`` (``<name>.png`` in one of
    ``texture_dirs``), or of a plain relative/absolute file name found there."""
    name = ref.split(":", 1)[1] if ref.startswith("skimage:") else ref
    for d in texture_dirs:
        for cand in (os.path.join(d, name), os.path.join(d, name + ".png")):
            if os.path.isfile(cand):
                return cand
    raise BuildError(f"texture {ref!r}: no file {name}.png in {', '.join(map(str, texture_dirs)) or '(no folders)'}"
                     " (hoi plan exports scikit-image textures to DIR/textures)")


def load_texture(ref: str, texture_dirs):
    """The bpy image of texture reference ``ref`` (:func:`resolve_image`). A file Blender cannot
    decode (corrupt, truncated, not a picture) raises :class:`BuildError` naming it, so the frame
    fails before rendering instead of rendering that surface magenta."""
    path = resolve_image(ref, texture_dirs)
    try:
        return compat.load_image(path, check_existing=True)
    except compat.ImageLoadError:
        hint = (" (delete it: the renderer re-exports a missing scikit-image picture when scikit-image is "
                "importable, and `hoi plan` writes them to DIR/textures)" if ref.startswith("skimage:") else "")
        raise BuildError(f"texture {ref!r}: {path}: Blender cannot read this picture (corrupt, truncated or "
                         f"not an image){hint}") from None


def _ramp(nt, fac_socket, c1, c2):
    ramp = nt.nodes.new("ShaderNodeValToRGB")
    ramp.color_ramp.elements[0].color = (*c1, 1.0)
    ramp.color_ramp.elements[1].color = (*c2, 1.0)
    nt.links.new(fac_socket, ramp.inputs["Fac"])
    return ramp.outputs["Color"]


def _coords(nt, has_uv: bool, scale: float):
    tc = nt.nodes.new("ShaderNodeTexCoord")
    mp = nt.nodes.new("ShaderNodeMapping")
    mp.inputs["Scale"].default_value = (scale, scale, scale)
    nt.links.new(tc.outputs["UV" if has_uv else "Generated"], mp.inputs["Vector"])
    return mp.outputs["Vector"]


def make_material(name: str, m: dict, has_uv: bool, texture_dirs=(), skin: bool = False):
    """Principled BSDF from a SceneSpec material; ``skin`` adds a fine tone variation."""
    import bpy

    mat = bpy.data.materials.new(name)
    nt = compat.node_tree(mat)
    bsdf = next(n for n in nt.nodes if n.bl_idname == "ShaderNodeBsdfPrincipled")
    base = [float(c) for c in m["base_color"]]
    bsdf.inputs["Base Color"].default_value = (*base, 1.0)
    bsdf.inputs["Roughness"].default_value = float(m["roughness"])
    bsdf.inputs["Metallic"].default_value = float(m["metallic"])
    tex = m.get("texture")
    color = None
    if tex is not None:
        kind, scale, c2 = tex["kind"], float(tex["scale"]), [float(c) for c in tex["color2"]]
        vec = _coords(nt, has_uv, scale)
        if kind == "checker":
            node = nt.nodes.new("ShaderNodeTexChecker")
            node.inputs["Scale"].default_value = 1.0
            node.inputs["Color1"].default_value = (*base, 1.0)
            node.inputs["Color2"].default_value = (*c2, 1.0)
            nt.links.new(vec, node.inputs["Vector"])
            color = node.outputs["Color"]
        elif kind in ("noise", "wave"):
            node = nt.nodes.new("ShaderNodeTexNoise" if kind == "noise" else "ShaderNodeTexWave")
            node.inputs["Scale"].default_value = 1.0
            nt.links.new(vec, node.inputs["Vector"])
            color = _ramp(nt, node.outputs["Fac"], base, c2)
        elif kind == "image":
            node = nt.nodes.new("ShaderNodeTexImage")
            node.image = load_texture(tex["image"], texture_dirs)
            node.extension = "REPEAT"
            if not has_uv:
                node.projection = "BOX"
                node.projection_blend = 0.2
            nt.links.new(vec, node.inputs["Vector"])
            color = node.outputs["Color"]
        else:
            raise BuildError(f"{name}: unknown texture kind {kind!r}")
    elif skin:
        # skin: the spec's tone with a fine, low-contrast blotchy variation
        vec = _coords(nt, False, 12.0)
        node = nt.nodes.new("ShaderNodeTexNoise")
        node.inputs["Scale"].default_value = 1.0
        node.inputs["Detail"].default_value = 4.0
        nt.links.new(vec, node.inputs["Vector"])
        dark = [c * 0.82 for c in base]
        light = [min(1.0, c * 1.08) for c in base]
        color = _ramp(nt, node.outputs["Fac"], dark, light)
    if color is not None:
        nt.links.new(color, bsdf.inputs["Base Color"])
    return mat


# ------------------------------------------------------------------------------------- world, lights
def build_world(scene, w: dict, texture_dirs=()):
    import bpy

    world = bpy.data.worlds.new("World")
    scene.world = world
    nt = compat.node_tree(world)
    out = next(n for n in nt.nodes if n.bl_idname == "ShaderNodeOutputWorld")
    bg = next((n for n in nt.nodes if n.bl_idname == "ShaderNodeBackground"), None) or nt.nodes.new("ShaderNodeBackground")
    bg.inputs["Color"].default_value = (*[float(c) for c in w["color"]], 1.0)
    bg.inputs["Strength"].default_value = float(w["strength"])
    shader = bg.outputs["Background"]
    if w.get("image"):
        # camera rays see the photograph as a backdrop (screen-space), other rays the plain colour
        tc = nt.nodes.new("ShaderNodeTexCoord")
        img = nt.nodes.new("ShaderNodeTexImage")
        img.image = load_texture(w["image"], texture_dirs)
        img.extension = "EXTEND"
        nt.links.new(tc.outputs["Window"], img.inputs["Vector"])
        bg2 = nt.nodes.new("ShaderNodeBackground")
        nt.links.new(img.outputs["Color"], bg2.inputs["Color"])
        bg2.inputs["Strength"].default_value = 1.0
        lp = nt.nodes.new("ShaderNodeLightPath")
        mix = nt.nodes.new("ShaderNodeMixShader")
        nt.links.new(lp.outputs["Is Camera Ray"], mix.inputs["Fac"])
        nt.links.new(bg.outputs["Background"], mix.inputs[1])
        nt.links.new(bg2.outputs["Background"], mix.inputs[2])
        shader = mix.outputs["Shader"]
    nt.links.new(shader, out.inputs["Surface"])
    return world


def build_light(i: int, li: dict):
    import bpy
    import mathutils

    ld = bpy.data.lights.new(f"light_{i:02d}", li["type"])
    ld.energy = float(li["energy"])
    ld.color = [float(c) for c in li["color"]]
    size = float(li["size"])
    if li["type"] == "AREA":
        ld.size = max(size, 1e-4)
    elif li["type"] == "SUN":
        ld.angle = math.radians(size)  # angular diameter, degrees in the spec (sample.py draws 0.5-5)
    else:
        ld.shadow_soft_size = size  # radius, metres
    ob = bpy.data.objects.new(f"light_{i:02d}", ld)
    ob.matrix_world = mathutils.Matrix(np.asarray(li["wTl"], dtype=np.float64).tolist())
    bpy.context.scene.collection.objects.link(ob)
    return ob


# ------------------------------------------------------------------------------------- scene
def configure_render(scene, render: dict, gt_passes: bool = True, threads: int | None = None) -> None:
    scene.render.engine = "CYCLES"
    cy = scene.cycles
    cy.samples = int(render["samples"])
    cy.seed = int(render["seed"])
    if hasattr(cy, "use_animated_seed"):
        cy.use_animated_seed = False
    cy.use_adaptive_sampling = False
    cy.max_bounces = 4
    cy.diffuse_bounces = 2
    cy.glossy_bounces = 2
    cy.transmission_bounces = 2
    cy.transparent_max_bounces = 4
    cy.caustics_reflective = False
    cy.caustics_refractive = False
    compat.set_denoise(scene, bool(render["denoise"]))
    scene.render.film_transparent = False
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    if threads:
        scene.render.threads_mode = "FIXED"
        scene.render.threads = int(threads)
    vl = scene.view_layers[0]
    vl.use_pass_combined = True
    vl.use_pass_z = gt_passes
    vl.use_pass_normal = gt_passes
    vl.use_pass_object_index = gt_passes
    compat.configure_multilayer_exr(scene.render.image_settings, "NONE")


def build_scene(spec: dict, base_dir: str, texture_dirs=(), gt_passes: bool = True,
                threads: int | None = None) -> dict:
    """Build the validated SceneSpec ``spec`` (mesh paths relative to ``base_dir``) into the
    current (empty) scene. Returns {"scene", "cameras": [camera objects in spec order], "objects"}."""
    import bpy

    scene = bpy.context.scene
    configure_render(scene, spec["render"], gt_passes, threads)
    texture_dirs = list(texture_dirs)
    objs = {}
    fmt.instance_table(len(spec["distractors"]))   # instance ids must fit uint8

    h = spec["hand"]
    hm = load_mesh(os.path.join(base_dir, h["mesh"]))
    objs["hand"] = mesh_object("hand", hm, h["wTh"],
                               make_material("skin", h["material"], hm["uv"] is not None, texture_dirs, skin=True),
                               fmt.INSTANCE_HAND)
    o = spec["object"]
    om = load_mesh(os.path.join(base_dir, o["mesh"]))
    objs["object"] = mesh_object("object", om, o["wTo"],
                                 make_material("object", o["material"], om["uv"] is not None, texture_dirs),
                                 fmt.INSTANCE_OBJECT)
    for i, d in enumerate(spec["distractors"]):
        dm = load_mesh(os.path.join(base_dir, d["mesh"]))
        objs[f"distractor_{i:02d}"] = mesh_object(
            f"distractor_{i:02d}", dm, d["wTo"],
            make_material(f"distractor_{i:02d}", d["material"], dm["uv"] is not None, texture_dirs),
            fmt.INSTANCE_DISTRACTOR0 + i)
    t = spec.get("table")
    if t is not None:
        tm = plane_mesh(*t["size"])
        objs["table"] = mesh_object("table", tm, t["wTt"],
                                    make_material("table", t["material"], True, texture_dirs),
                                    fmt.INSTANCE_TABLE, smooth=False)
    for i, li in enumerate(spec["lights"]):
        build_light(i, li)
    build_world(scene, spec["world"], texture_dirs)
    cams = []
    for c in spec["cameras"]:
        fx, fy = float(c["K"][0][0]), float(c["K"][1][1])
        if abs(fx - fy) > 1e-9 * max(abs(fx), abs(fy)):
            # measured on bpy 5.0.1: a pixel aspect other than 1 makes the multilayer EXR of the passes
            # unwritable ("Conflicting attributes found for header :: ... 'pixelAspectRatio'"), after
            # the whole render; refuse it before
            raise BuildError(f"camera {c['name']}: fx {fx:.6g} != fy {fy:.6g} (non-square pixels): Blender cannot "
                             "write the render passes of non-square pixels; give the camera square pixels (fx = fy)")
        cd = bpy.data.cameras.new(c["name"])
        cd.clip_start, cd.clip_end = CLIP_START, CLIP_END
        ob = bpy.data.objects.new(c["name"], cd)
        scene.collection.objects.link(ob)
        compat.apply_camera(scene, ob, c["K"], c["cTw"], c["width"], c["height"])
        cams.append(ob)
    scene.camera = cams[0]
    return {"scene": scene, "cameras": cams, "objects": objs}
