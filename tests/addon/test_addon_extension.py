"""The extension zip: built and validated with bpy's bundled extension CLI, installed with
bpy.ops.extensions.package_install_files, enabled, used, disabled (in a fresh Blender session)."""
from __future__ import annotations

import subprocess
import sys
import zipfile


import json
import os

import pytest

#: the Pythons whose bpy the built extension is installed into: this venv's (bpy 5.0) and, where the
#: Makefile made it, a venv with bpy 4.2 LTS (HOI_BPY42_PYTHON; blender_manifest.toml declares 4.2+)
BLENDERS = [pytest.param(sys.executable, id="bpy-5.0"),
            pytest.param(os.environ.get("HOI_BPY42_PYTHON", ""), id="bpy-4.2")]

SMOKE = """
import json, sys
import bpy
import addon_utils
zip_path, result, planned, expect = sys.argv[sys.argv.index("--") + 1:]
bpy.ops.wm.read_factory_settings(use_empty=True)
r = bpy.ops.extensions.package_install_files(filepath=zip_path, repo="user_default", enable_on_install=True)
assert r == {'FINISHED'}, r
mod = "bl_ext.user_default.hoi_toolkit"
assert mod in bpy.context.preferences.addons, list(bpy.context.preferences.addons.keys())
assert bpy.app.version_string.startswith(expect), (bpy.app.version_string, expect)
prefs = bpy.context.preferences.addons[mod].preferences
assert hasattr(prefs, "python_path")
# import a result, re-pose and re-shape its hand
assert bpy.ops.import_scene.hoi_result(filepath=result) == {'FINISHED'}
assert "HOI res" in bpy.data.collections
arm = next(o for o in bpy.data.collections["HOI res"].objects if o.type == "ARMATURE")
bpy.context.view_layer.objects.active = arm
assert bpy.ops.hoi.pose_hand(pose="fist") == {'FINISHED'}
assert bpy.ops.hoi.hand_shape(betas=[1.0] + [0.0] * 9) == {'FINISHED'}
assert bpy.ops.hoi.add_hand(pose="pinch") == {'FINISHED'}
# render a planned folder with the vendored renderer (a child process of this Blender's Python)
s = bpy.context.scene.hoi.render
s.mode, s.planned_dir, s.import_first = "PLANNED", planned, True
assert bpy.ops.hoi.render_dataset() == {'FINISHED'}
import sys as _s
assert _s.modules[mod + ".core"].VENDORED
addon_utils.disable(mod, default_set=True)
assert not hasattr(bpy.types, "HOI_FH_result")
print("ok", bpy.app.version_string)
"""


@pytest.mark.parametrize("python", BLENDERS)
def test_zip_builds_validates_installs(build_tool, tmp_path, result_dir, python):
    """Built, validated, installed, enabled and used — import, pose, shape, add a hand, render a
    planned folder with the vendored renderer — in each Blender the manifest supports that is here:
    bpy 5.0 (this venv) and bpy 4.2 LTS (issue 17: CI ran the extension on 5.0 only)."""
    if not python:
        if os.environ.get("CI"):
            pytest.fail("HOI_BPY42_PYTHON is not set: `make test` creates .venv-bpy42 (bpy 4.2) for this test")
        pytest.skip("HOI_BPY42_PYTHON not set (`make test` sets it; CI requires it)")
    zip_path = build_tool.build(tmp_path / "build")  # runs `blender_ext.py validate` on the zip
    names = zipfile.ZipFile(zip_path).namelist()
    assert "blender_manifest.toml" in names and "__init__.py" in names
    # the GPL-3.0-or-later text the manifest declares (issue 17)
    assert "LICENSE" in names
    lic = zipfile.ZipFile(zip_path).read("LICENSE").decode()
    assert lic.lstrip().startswith("GNU GENERAL PUBLIC LICENSE") and "Version 3, 29 June 2007" in lic
    assert "_vendor/hoi_core/progress.py" in names
    assert "_vendor/hoi_core/result.py" in names
    assert "_vendor/hoi_core/hand/numpy_hand.py" in names
    assert any(n.startswith("_vendor/hoi_core/hand/data/") for n in names)
    assert "_vendor/hoi_core/scene/spec.py" in names and "_vendor/render_jobs/run.py" in names
    assert not any("torch" in n or n.endswith(".pyc") for n in names)
    assert not any(n.startswith("_vendor/hoi_core/hand/model.py") for n in names)
    out, _ = result_dir
    from hoi_core.scene import spec

    planned = tmp_path / "planned"
    spec.example_spec(planned / "plan" / "000000", n_cameras=2, width=40, height=40, n_distractors=0)
    (planned / "plan.json").write_text(json.dumps({"format": "hoi-plan", "version": 1, "frames": [
        {"id": "000000", "split": "train", "scene": "plan/000000/scene.json"}]}))
    from hoi_core.data import format as fmt
    from render_jobs import job

    # the pictures `hoi plan` exports (a stock Blender has no scikit-image to make them)
    job.ensure_textures(spec.load(planned / "plan" / "000000" / "scene.json"), fmt.textures_dir(planned))
    expect = "5.0" if python == sys.executable else "4.2"
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH",)}   # only the zip's own code
    env["BLENDER_USER_RESOURCES"] = str(tmp_path / "blender_user")
    p = subprocess.run([python, "-c", SMOKE, "--", str(zip_path), str(out), str(planned), expect],
                       capture_output=True, text=True, timeout=300, cwd=str(tmp_path), env=env)
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert p.stdout.strip().splitlines()[-1].startswith("ok " + expect)
    assert (planned / "frames" / "000000" / "views" / "01" / "rgb.png").is_file()


def test_build_refuses_heavy_module_level_import(build_tool, monkeypatch):
    """A vendored module importing torch at module level fails the build, naming the chain."""
    import pytest

    with pytest.raises(build_tool.BuildError, match="torch"):
        build_tool.closure(["hoi_core.hand.model"])


def test_import_rewriting(build_tool):
    src = ("from hoi_core.hand import skeleton\n"
           "from hoi_core.errors import InputError\n"
           "import hoi_core.scene.spec as spec\n"
           "def f():\n    from hoi_core import result\n")
    out = build_tool.rewrite_imports("hoi_core.hand.numpy_hand", src)
    assert out.splitlines() == ["from ..hand import skeleton", "from ..errors import InputError",
                                "from ..scene import spec as spec", "def f():", "    from .. import result"]
