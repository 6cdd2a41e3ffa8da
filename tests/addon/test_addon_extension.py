"""The extension zip: built and validated with bpy's bundled extension CLI, installed with
bpy.ops.extensions.package_install_files, enabled, used, disabled (in a fresh Blender session)."""
from __future__ import annotations

import subprocess
import sys
import zipfile


def test_zip_builds_validates_installs(build_tool, tmp_path, result_dir):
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
    code = f"""
import bpy
import addon_utils
bpy.ops.wm.read_factory_settings(use_empty=True)
r = bpy.ops.extensions.package_install_files(filepath={str(zip_path)!r}, repo="user_default",
                                             enable_on_install=True)
assert r == {{'FINISHED'}}, r
mod = "bl_ext.user_default.hoi_toolkit"
assert mod in bpy.context.preferences.addons, list(bpy.context.preferences.addons.keys())
prefs = bpy.context.preferences.addons[mod].preferences
assert hasattr(prefs, "python_path")
assert bpy.ops.import_scene.hoi_result(filepath={str(out)!r}) == {{'FINISHED'}}
assert "HOI res" in bpy.data.collections
import sys
assert sys.modules[mod + ".core"].VENDORED
addon_utils.disable(mod, default_set=True)
assert not hasattr(bpy.types, "HOI_FH_result")
print("ok")
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=180)
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.strip().splitlines()[-1] == "ok"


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
