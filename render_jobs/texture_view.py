"""Render a Result's textured hand and object into calibrated cameras (Cycles CPU, bpy).

The measurement side of texture baking (``bench/texture_quality.py``, docs/texture.md): what a
baked texture looks like from a camera, pixel for pixel, with nothing but the texture in the image.

* the scene is Blender's factory empty scene; the result's hand and object are imported in the
  world frame (``Result.mesh_w``), flat-shaded, with their UVs per loop (the meshes are split at
  the UV seams, so a loop's UV is its vertex's UV);
* each part's material is an Emission shader of strength 1 fed by its texture (an Image Texture
  node, sRGB, bilinear, clamped at the border) or by a flat sRGB colour; there are no lights and
  the world is black, so a camera ray returns the texture's value and nothing else;
* the view transform is ``Standard`` (look None, exposure 0, gamma 1) and dithering is off, so an
  output pixel's sRGB value equals the texture's sRGB value (bilinear in linear light between
  texels); the film is transparent, so alpha is the coverage;
* the pixel filter is a box one pixel wide by default (each pixel is the mean over its own area,
  no blur from neighbours), 16 samples, no denoising, fixed seed; cameras go through
  :func:`render_jobs.compat.apply_camera`, the renderer's own OpenCV → Blender conversion.

Outputs, per camera ``NAME`` and mode (``texture`` / ``flat``), in ``OUT``:

* ``NAME_<mode>.png``: RGBA 8-bit, sRGB, straight alpha;
* ``NAME_alpha.png``: coverage 0..255 (the alpha, the same for every mode);
* ``NAME_part.png``: uint8 part seen at each pixel: 0 nothing, 1 hand, 2 object (the dataset's
  instance ids, hoi_core.data.format), from a one-sample render with an id colour per part (so the
  part of one random point in the pixel, like the dataset's first-sample Object Index);
* ``renders.json``: the settings, the files per camera and the timings.

Usage (runs in its own process: importing bpy costs a second and a scene's state stays there)::

    python -m render_jobs.texture_view RESULT_DIR --out DIR [--views 00,03] [--cameras CAMS.json]
        [--modes texture,flat] [--flat hand=0.8,0.6,0.5 --flat object=0.5,0.5,0.5]
        [--samples 16] [--filter box|gaussian|blackman-harris] [--filter-width 1.0] [--threads N]

``--views`` picks cameras from the result's own views (default: all of them when no
``--cameras`` is given); ``CAMS.json`` is a list of ``camera.json``-style objects
(``name``, ``K``, ``cTw``, ``width``, ``height``; optional ``modes`` to render that camera in only
some of the modes). A flat colour is sRGB in 0..1.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np

from hoi_core.data import format as fmt   # standard library only
from render_jobs import build, compat

PART_IDS = {"hand": fmt.INSTANCE_HAND, "object": fmt.INSTANCE_OBJECT}
MODES = ("texture", "flat")
ID_CHANNEL = {"hand": 0, "object": 1}   # the colour channel of each part's id render
FILTERS = {"box": "BOX", "gaussian": "GAUSSIAN", "blackman-harris": "BLACKMAN_HARRIS"}


class TextureViewError(ValueError):
    """Bad input to the texture view renderer (names the file or option)."""


def srgb_to_linear(c) -> np.ndarray:
    c = np.clip(np.asarray(c, np.float64), 0.0, 1.0)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def check_camera(cam: dict, where: str, modes=MODES) -> dict:
    try:
        K = np.asarray(cam["K"], np.float64)
        cTw = np.asarray(cam["cTw"], np.float64)
        W, H = int(cam["width"]), int(cam["height"])
        name = str(cam["name"])
    except (KeyError, TypeError, ValueError) as e:
        raise TextureViewError(f"{where}: a camera needs name, K, cTw, width, height ({e})") from None
    if K.shape != (3, 3) or cTw.shape != (4, 4) or W <= 0 or H <= 0:
        raise TextureViewError(f"{where}: camera {name!r} has K {K.shape}, cTw {cTw.shape}, {W}x{H}")
    if not name or "/" in name or name.startswith("."):
        raise TextureViewError(f"{where}: camera name {name!r} cannot be a file name prefix")
    modes = tuple(cam.get("modes") or modes)
    return {"name": name, "K": K, "cTw": cTw, "width": W, "height": H, "modes": modes}


# ----------------------------------------------------------------------------------------- scene
def _emission_material(name: str):
    """A material whose surface is one Emission shader (strength 1); returns (material, its
    emission node)."""
    import bpy

    mat = bpy.data.materials.new(name)
    nt = compat.node_tree(mat)
    for n in list(nt.nodes):
        nt.nodes.remove(n)
    out = nt.nodes.new("ShaderNodeOutputMaterial")
    em = nt.nodes.new("ShaderNodeEmission")
    em.inputs["Strength"].default_value = 1.0
    nt.links.new(em.outputs["Emission"], out.inputs["Surface"])
    # the mesh is no light source for other surfaces (there are none): skip building a light tree
    for holder in (mat, getattr(mat, "cycles", None)):
        if holder is not None and hasattr(holder, "emission_sampling"):
            holder.emission_sampling = "NONE"
    return mat, em


def texture_material(name: str, image_path: str, interpolation: str = "Linear"):
    import bpy

    mat, em = _emission_material(name)
    nt = mat.node_tree
    try:  # a picture Blender cannot decode would render magenta: refuse it
        img = compat.load_image(os.path.abspath(image_path), check_existing=False)
    except compat.ImageLoadError as e:
        raise TextureViewError(str(e)) from None
    img.colorspace_settings.name = "sRGB"
    img.alpha_mode = "NONE"
    tex = nt.nodes.new("ShaderNodeTexImage")
    tex.image = img
    tex.interpolation = interpolation
    tex.extension = "EXTEND"
    uvn = nt.nodes.new("ShaderNodeUVMap")
    uvn.uv_map = "UVMap"
    nt.links.new(uvn.outputs["UV"], tex.inputs["Vector"])
    nt.links.new(tex.outputs["Color"], em.inputs["Color"])
    return mat


def flat_material(name: str, srgb):
    mat, em = _emission_material(name)
    em.inputs["Color"].default_value = (*[float(c) for c in srgb_to_linear(srgb)], 1.0)
    return mat


def configure(scene, samples: int = 16, filter_type: str = "BOX", filter_width: float = 1.0,
              threads: int | None = None) -> None:
    import bpy

    scene.render.engine = "CYCLES"
    compat.select_device(scene, "cpu")
    cy = scene.cycles
    cy.samples = int(samples)
    cy.seed = 0
    if hasattr(cy, "use_animated_seed"):
        cy.use_animated_seed = False
    cy.use_adaptive_sampling = False
    compat.set_denoise(scene, False)
    cy.max_bounces = 0                    # camera rays only: emission seen directly
    cy.pixel_filter_type = filter_type
    cy.filter_width = float(filter_width)
    scene.render.film_transparent = True
    scene.render.dither_intensity = 0.0
    scene.display_settings.display_device = "sRGB"
    scene.view_settings.view_transform = "Standard"
    scene.view_settings.look = "None"
    scene.view_settings.exposure = 0.0
    scene.view_settings.gamma = 1.0
    scene.view_settings.use_curve_mapping = False
    if threads:
        scene.render.threads_mode = "FIXED"
        scene.render.threads = int(threads)
    world = bpy.data.worlds.new("black")
    world.color = (0.0, 0.0, 0.0)
    scene.world = world
    vl = scene.view_layers[0]
    vl.use_pass_combined = True
    vl.use_pass_object_index = False
    vl.use_pass_z = False


def _png_settings(isf) -> None:
    if hasattr(isf, "media_type"):
        isf.media_type = "IMAGE"
    isf.file_format = "PNG"
    isf.color_mode = "RGBA"
    isf.color_depth = "8"
    isf.compression = 15


def _read_rgba(path) -> np.ndarray:
    """An 8-bit RGBA PNG as (H, W, 4) uint8, row 0 at the top (bpy; Blender's own Python has no
    Pillow). Byte images' ``pixels`` are the stored code values / 255."""
    import bpy

    img = bpy.data.images.load(path, check_existing=False)
    try:
        img.colorspace_settings.name = "Non-Color"
        W, H = img.size
        px = np.empty(W * H * img.channels, np.float32)
        img.pixels.foreach_get(px)
        px = px.reshape(H, W, img.channels)[::-1]
        if img.channels == 3:
            px = np.concatenate([px, np.ones((H, W, 1), np.float32)], 2)
        return np.rint(px * 255).astype(np.uint8)
    finally:
        bpy.data.images.remove(img)


def render_views(result_dir, cameras: list[dict], out_dir, modes=("texture",), flat: dict | None = None,
                 samples: int = 16, filter_type: str = "BOX", filter_width: float = 1.0,
                 threads: int | None = None) -> dict:
    """Render the result at ``result_dir`` into ``cameras`` (dicts as in camera.json, optional
    ``modes``) in each of ``modes``; writes into ``out_dir`` and returns the ``renders.json`` dict."""
    import bpy

    from hoi_core.result import read_result

    t0 = time.perf_counter()
    modes = tuple(modes)
    bad = [m for m in modes if m not in MODES]
    if bad or not modes:
        raise TextureViewError(f"--modes {','.join(modes)}: choose from {', '.join(MODES)}")
    flat = dict(flat or {})
    res = read_result(result_dir)
    parts = {p: res.mesh_w(p) for p in PART_IDS if res.mesh_w(p) is not None}
    if not parts:
        raise TextureViewError(f"{result_dir}: the result has neither a hand nor an object mesh")
    cams = [check_camera(c, f"camera {i}", modes) for i, c in enumerate(cameras)]
    if not cams:
        raise TextureViewError("no camera to render (give --views or --cameras)")
    if len({c["name"] for c in cams}) != len(cams):
        raise TextureViewError("camera names must be unique")
    for c in cams:
        extra = [m for m in c["modes"] if m not in modes]
        if extra:
            raise TextureViewError(f"camera {c['name']!r} asks for modes {extra} not in --modes")
    for p in parts:
        if "texture" in modes:
            tex = getattr(res, f"{p}_texture")
            if tex is None or parts[p].uv is None:
                raise TextureViewError(f"{result_dir}: the {p} has no texture (or no uv) to render")
        if "flat" in modes and p not in flat:
            raise TextureViewError(f"--modes flat: no flat colour for the {p} (give --flat {p}=r,g,b)")
    os.makedirs(out_dir, exist_ok=True)

    scene = compat.reset_scene()
    configure(scene, samples, filter_type, filter_width, threads)
    id_mats = {p: flat_material(f"{p}_id", np.eye(3)[ID_CHANNEL[p]]) for p in parts}
    # the renderer's own mesh builder (per-loop UVs from the split vertices), flat-shaded; each mode
    # swaps the materials below
    objs = {p: build.mesh_object(p, {"vertices": m.vertices, "faces": m.faces, "uv": m.uv}, np.eye(4),
                                 id_mats[p], PART_IDS[p], smooth=False) for p, m in parts.items()}
    mats = {}
    for p in parts:
        if "texture" in modes:
            mats[(p, "texture")] = texture_material(f"{p}_texture", str(getattr(res, f"{p}_texture")))
        if "flat" in modes:
            mats[(p, "flat")] = flat_material(f"{p}_flat", flat[p])
    cam_obj = bpy.data.objects.new("camera", bpy.data.cameras.new("camera"))
    cam_obj.data.clip_start, cam_obj.data.clip_end = 1e-3, 1e3
    scene.collection.objects.link(cam_obj)
    scene.camera = cam_obj
    t_build = time.perf_counter() - t0

    _png_settings(scene.render.image_settings)
    files, t_render = {}, 0.0
    for c in cams:
        compat.apply_camera(scene, cam_obj, c["K"], c["cTw"], c["width"], c["height"])
        entry = {}
        for mode in (m for m in modes if m in c["modes"]):
            for p, ob in objs.items():
                ob.data.materials.clear()
                ob.data.materials.append(mats[(p, mode)])
            t1 = time.perf_counter()
            bpy.ops.render.render(write_still=False)
            t_render += time.perf_counter() - t1
            png = os.path.join(out_dir, f"{c['name']}_{mode}.png")
            bpy.data.images["Render Result"].save_render(png, scene=scene)
            entry[mode] = os.path.basename(png)
        # part ids: one sample per pixel of an id colour per part (red hand, green object), i.e.
        # the part a pixel's first sample hits. (Not the Object Index pass: bpy 5.0.1 cannot write
        # the multilayer EXR that carries it when the pixel aspect is not 1, i.e. fx != fy.)
        for p, ob in objs.items():
            ob.data.materials.clear()
            ob.data.materials.append(id_mats[p])
        scene.cycles.samples = 1
        t1 = time.perf_counter()
        bpy.ops.render.render(write_still=False)
        t_render += time.perf_counter() - t1
        scene.cycles.samples = int(samples)
        tmp = os.path.join(out_dir, f".{c['name']}_id.png")
        bpy.data.images["Render Result"].save_render(tmp, scene=scene)
        rgba = _read_rgba(tmp)
        os.remove(tmp)
        part = np.zeros(rgba.shape[:2], np.uint8)
        hit = rgba[..., 3] >= 128
        for p in objs:
            part[hit & (rgba[..., ID_CHANNEL[p]] >= 128)] = PART_IDS[p]
        _write_gray(os.path.join(out_dir, f"{c['name']}_part.png"), part)
        alpha = _read_rgba(os.path.join(out_dir, entry[next(iter(entry))]))[..., 3]
        _write_gray(os.path.join(out_dir, f"{c['name']}_alpha.png"), alpha)
        entry["part"] = f"{c['name']}_part.png"
        entry["alpha"] = f"{c['name']}_alpha.png"
        files[c["name"]] = entry
    doc = {
        "result": os.path.abspath(str(result_dir)), "parts": sorted(parts), "modes": list(modes),
        "flat_srgb": {p: [float(x) for x in v] for p, v in flat.items()},
        "settings": {"engine": "CYCLES", "device": "CPU", "samples": int(samples), "denoise": False,
                     "pixel_filter": filter_type, "filter_width": float(filter_width),
                     "view_transform": scene.view_settings.view_transform,
                     "display_device": scene.display_settings.display_device,
                     "blender": ".".join(map(str, compat.blender_version()))},
        "files": files,
        "timings": {"build_s": round(t_build, 4), "render_s": round(t_render, 4),
                    "total_s": round(time.perf_counter() - t0, 4)},
    }
    with open(os.path.join(out_dir, "renders.json"), "w") as fh:
        json.dump(doc, fh, indent=1)
    return doc


def _write_gray(path: str, a) -> None:
    from render_jobs.writer import write_png

    write_png(path, np.asarray(a).astype(np.uint8))


# ----------------------------------------------------------------------------------------- CLI
def _flat_arg(text: str):
    try:
        part, rgb = text.split("=", 1)
        c = [float(x) for x in rgb.split(",")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--flat {text!r}: expected PART=r,g,b (sRGB 0..1)") from None
    if part not in PART_IDS or len(c) != 3 or not all(0.0 <= x <= 1.0 for x in c):
        raise argparse.ArgumentTypeError(f"--flat {text!r}: expected hand|object=r,g,b with 0 <= r,g,b <= 1")
    return part, c


def parse_args(argv):
    ap = argparse.ArgumentParser(prog="python -m render_jobs.texture_view", description=__doc__.split("\n")[0])
    ap.add_argument("result", help="a Result folder (result.json, meshes with uv, textures/)")
    ap.add_argument("--out", required=True, help="output folder")
    ap.add_argument("--views", default=None, help="the result's own views to render: names or indices, comma-separated")
    ap.add_argument("--cameras", default=None, help="JSON file: a list of camera.json-style objects with a name")
    ap.add_argument("--modes", default="texture", help="texture, flat or texture,flat")
    ap.add_argument("--flat", action="append", type=_flat_arg, default=[], help="PART=r,g,b flat sRGB colour")
    ap.add_argument("--samples", type=int, default=16)
    ap.add_argument("--filter", choices=sorted(FILTERS), default="box")
    ap.add_argument("--filter-width", type=float, default=1.0)
    ap.add_argument("--threads", type=int, default=None)
    return ap.parse_args(argv)


def cameras_from_args(args) -> list[dict]:
    from hoi_core.result import read_result

    cams = []
    if args.views is not None or args.cameras is None:
        res = read_result(args.result)
        names = [v.name for v in res.views]
        want = names if args.views in (None, "", "all") else [t.strip() for t in args.views.split(",") if t.strip()]
        for tok in want:
            name = tok
            if tok not in names and tok.isdigit():
                # an index: the dataset's view name ("3" -> "03"), else the position in the result
                name = f"{int(tok):02d}" if f"{int(tok):02d}" in names else (
                    names[int(tok)] if int(tok) < len(names) else tok)
            if name not in names:
                raise TextureViewError(f"--views: {tok!r} is not a view of {args.result} ({', '.join(names)})")
            v = res.view(name)
            cams.append({"name": v.name, "K": v.K, "cTw": v.cTw, "width": v.width, "height": v.height})
    if args.cameras is not None:
        extra = fmt.read_json(args.cameras, "the --cameras list", error=TextureViewError)
        if not isinstance(extra, list):
            raise TextureViewError(f"--cameras {args.cameras}: expected a JSON list of cameras")
        cams += extra
    return cams


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    from hoi_core.errors import InputError

    modes = [m.strip() for m in args.modes.split(",") if m.strip()]
    try:
        doc = render_views(args.result, cameras_from_args(args), args.out, modes, dict(args.flat),
                           args.samples, FILTERS[args.filter], args.filter_width, args.threads)
    except (TextureViewError, InputError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"rendered {len(doc['files'])} camera(s) x {len(modes)} mode(s) into {args.out} "
          f"in {doc['timings']['total_s']:.2f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
