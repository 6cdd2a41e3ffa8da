"""Add-on preferences: the Python interpreter that runs the toolkit's heavy commands."""
from __future__ import annotations

import bpy
from bpy.props import StringProperty


class HOI_AP_preferences(bpy.types.AddonPreferences):
    bl_idname = __package__

    python_path: StringProperty(
        name="Toolkit Python",
        subtype="FILE_PATH",
        description="A Python interpreter with HOI Toolkit installed (e.g. <repo>/.venv/bin/python); "
                    "runs `hoi reconstruct` and `hoi render`. Empty: use Blender's own Python when "
                    "it can import torch and hoi_core")

    def draw(self, context):
        col = self.layout.column()
        col.prop(self, "python_path")
        col.label(text="Reconstruction and planning need torch; they run in a separate process,")
        col.label(text="so Blender stays responsive and the job can be cancelled (Esc).")


def get(context=None):
    """This add-on's preferences (None when not registered through the add-on system)."""
    context = context or bpy.context
    addon = context.preferences.addons.get(__package__)
    return addon.preferences if addon is not None else None


def register():
    bpy.utils.register_class(HOI_AP_preferences)


def unregister():
    bpy.utils.unregister_class(HOI_AP_preferences)
