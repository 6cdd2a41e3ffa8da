"""``hoi doctor``: check the installation and say how to fix what is broken."""
from __future__ import annotations

import importlib
import os
import shutil
import subprocess
import sys
import tempfile
import textwrap

FIX_INSTALL = "run `make venv` (or `pip install -e . -c constraints.txt`) in the repository"


def register(sub) -> None:
    p = sub.add_parser("doctor", help="check versions, devices, EXR I/O and a tiny Blender render")
    p.add_argument("--no-render", action="store_true", help="skip the bpy Cycles test render")
    from hoi_core.cli import jsonout
    jsonout.add(p)
    p.set_defaults(func=run)


def _version(mod_name: str) -> tuple[bool, str]:
    try:
        mod = importlib.import_module(mod_name)
    except Exception as e:  # report any import failure, never crash the doctor
        return False, f"import failed: {type(e).__name__}: {e}"
    v = getattr(mod, "__version__", None)
    if v is None and mod_name == "bpy":
        v = mod.app.version_string
    if v is None and mod_name == "OpenEXR":
        v = getattr(mod, "OPENEXR_VERSION", None) or "unknown"
    return True, str(v)


def check_exr_roundtrip() -> tuple[bool, str]:
    import numpy as np

    try:
        import OpenEXR
    except ImportError as e:
        return False, f"OpenEXR missing ({e}); {FIX_INSTALL}"
    arr = np.linspace(0, 1, 12 * 7, dtype=np.float32).reshape(12, 7)
    with tempfile.TemporaryDirectory() as d:
        p = os.path.join(d, "t.exr")
        header = {"compression": OpenEXR.ZIP_COMPRESSION, "type": OpenEXR.scanlineimage}
        OpenEXR.File(header, {"Z": arr}).write(p)
        with OpenEXR.File(p, separate_channels=True) as f:
            back = f.parts[0].channels["Z"].pixels
    if back.shape != arr.shape or not np.array_equal(back, arr):
        return False, "EXR read-back differs from what was written"
    return True, "float32 12x7 written and read back exactly"


_RENDER_SCRIPT = textwrap.dedent(
    """
    import bpy, sys
    bpy.ops.wm.read_factory_settings(use_empty=True)
    sc = bpy.context.scene
    bpy.ops.mesh.primitive_cube_add(size=1.0)
    cam_data = bpy.data.cameras.new("cam"); cam = bpy.data.objects.new("cam", cam_data)
    sc.collection.objects.link(cam); sc.camera = cam; cam.location = (0, -4, 0); cam.rotation_euler = (1.5708, 0, 0)
    light = bpy.data.objects.new("sun", bpy.data.lights.new("sun", "SUN")); sc.collection.objects.link(light)
    sc.render.engine = "CYCLES"; sc.cycles.device = "CPU"; sc.cycles.samples = 1
    sc.cycles.use_denoising = False
    sc.render.resolution_x = sc.render.resolution_y = 32
    sc.render.filepath = sys.argv[-1]
    sc.render.image_settings.file_format = "PNG"
    bpy.ops.render.render(write_still=True)
    """
)


def check_bpy_render() -> tuple[bool, str]:
    with tempfile.TemporaryDirectory() as d:
        out = os.path.join(d, "r.png")
        env = dict(os.environ)
        env.setdefault("BLENDER_USER_RESOURCES", os.path.join(d, "blender_user"))
        env.setdefault("XDG_CACHE_HOME", os.path.join(d, "cache"))
        try:
            r = subprocess.run(
                [sys.executable, "-c", _RENDER_SCRIPT, out],
                capture_output=True, text=True, timeout=300, env=env,
            )
        except subprocess.TimeoutExpired:
            return False, "bpy test render timed out after 300 s"
        if r.returncode != 0 or not os.path.exists(out):
            tail = (r.stderr or r.stdout).strip().splitlines()[-3:]
            return False, "bpy Cycles render failed: " + " | ".join(tail) + f"; {FIX_INSTALL}"
        from PIL import Image

        size = Image.open(out).size
    return True, f"Cycles CPU rendered a 32x32 PNG {size}"


def run(args) -> int:
    rows: list[tuple[str, bool, str]] = []
    for mod, label in [("numpy", "numpy"), ("torch", "torch"), ("bpy", "bpy"),
                       ("trimesh", "trimesh"), ("OpenEXR", "OpenEXR"), ("ray", "ray (--ray)")]:
        ok, v = _version(mod)
        rows.append((label, ok, v if ok else f"{v}; {FIX_INSTALL}"))
    ok_np, v_np = _version("numpy")
    if ok_np and not v_np.startswith("1."):
        rows.append(("numpy<2", False, f"numpy {v_np} breaks bpy 5.0.1; reinstall with the constraints file"))
    rows.append(("cpu threads", True, f"{os.cpu_count()} logical CPUs"))
    try:
        import torch

        dev = "cuda (" + torch.cuda.get_device_name(0) + ")" if torch.cuda.is_available() else "cpu"
        rows.append(("torch device", True, f"{dev}; torch threads {torch.get_num_threads()}"))
    except Exception as e:
        rows.append(("torch device", False, f"{type(e).__name__}: {e}"))
    blender = shutil.which("blender")
    rows.append(("blender on PATH", True,
                 blender or "not found (optional: only `blender -b -P render_jobs/run.py` needs it; "
                            "`python -m render_jobs` uses bpy)"))
    rows.append(("EXR round trip", *check_exr_roundtrip()))
    if not args.no_render:
        rows.append(("bpy render", *check_bpy_render()))
    width = max(len(r[0]) for r in rows)
    broken = 0
    for name, ok, msg in rows:
        broken += not ok
        print(f"{'ok ' if ok else 'BAD'} {name:<{width}}  {msg}")
    from hoi_core.cli import jsonout
    jsonout.emit(args, {"ok": not broken, "problems": broken,
                        "checks": [{"name": name, "ok": ok, "message": msg} for name, ok, msg in rows]})
    if broken:
        print(f"{broken} problem(s) found", file=sys.stderr)
        return 1
    print("all checks passed")
    return 0
