"""register()/unregister() leave nothing behind: classes, menus, properties, handlers."""
from __future__ import annotations


def _state(bpy):
    handlers = {n: len(getattr(bpy.app.handlers, n)) for n in dir(bpy.app.handlers)
                if not n.startswith("_") and isinstance(getattr(bpy.app.handlers, n), list)}
    return {
        "scene_props": set(bpy.types.Scene.bl_rna.properties.keys()),
        "wm_props": set(bpy.types.WindowManager.bl_rna.properties.keys()),
        "import_menu": len(bpy.types.TOPBAR_MT_file_import._dyn_ui_initialize()),
        "add_menu": len(bpy.types.VIEW3D_MT_mesh_add._dyn_ui_initialize()),
        "handlers": handlers,
        "hoi_ops": sorted(dir(bpy.ops.hoi)),
        "timers": bpy.app.timers.is_registered,
    }


def _all_classes(addon):
    from hoi_toolkit import operators, prefs, props, ui  # noqa: F401

    out = list(props.CLASSES) + list(ui.CLASSES) + [prefs.HOI_AP_preferences]
    for m in (operators.import_result, operators.hand, operators.jobs):
        out += list(m.CLASSES)
    return out


def test_register_unregister_clean(addon):
    import bpy

    bpy.ops.wm.read_factory_settings(use_empty=True)
    before = _state(bpy)
    for _ in range(2):  # twice: re-registering in one session works
        addon.register()
        during = _state(bpy)
        assert "hoi" in during["scene_props"] and "hoi_job" in during["wm_props"]
        assert during["import_menu"] == before["import_menu"] + 1
        assert during["add_menu"] == before["add_menu"] + 1
        assert {"add_hand", "pose_hand", "render_dataset", "reconstruct", "cancel_job"} <= set(during["hoi_ops"])
        assert all(c.is_registered for c in _all_classes(addon))
        assert hasattr(bpy.types, "HOI_FH_result")
        addon.unregister()
        after = _state(bpy)
        assert after["scene_props"] == before["scene_props"]
        assert after["wm_props"] == before["wm_props"]
        assert after["import_menu"] == before["import_menu"]
        assert after["add_menu"] == before["add_menu"]
        assert after["handlers"] == before["handlers"]
        assert not any(c.is_registered for c in _all_classes(addon))
        assert not hasattr(bpy.types, "HOI_FH_result")


def test_no_torch_at_import(staged):
    """Importing and registering the extension never imports torch (nor the repository's hoi_core)."""
    import subprocess
    import sys

    code = f"""
import sys
class Block:
    def find_spec(self, name, path=None, target=None):
        if name.split('.')[0] in ('torch', 'hoi_core', 'render_jobs', 'trimesh', 'scipy'):
            raise ImportError('blocked: ' + name)
sys.meta_path.insert(0, Block())
import bpy
sys.path.insert(0, {str(staged.parent)!r})
import hoi_toolkit
hoi_toolkit.register()
assert hoi_toolkit.core.numpy_hand() is not None
assert hoi_toolkit.core.poses() is not None
print(bpy.ops.hoi.add_hand(pose='fist'))
hoi_toolkit.unregister()
print('torch' in sys.modules)
"""
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert p.returncode == 0, p.stderr
    lines = p.stdout.strip().splitlines()
    assert lines[-2:] == ["{'FINISHED'}", "False"], p.stdout
