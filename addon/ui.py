"""The 3D View sidebar tab "HOI": import, hands, render a dataset, reconstruct, job progress."""
from __future__ import annotations

import bpy

from . import core, prefs, process, scene_frame
from .operators import hand as hand_ops
from .operators import jobs


class _HOIPanel:
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "HOI"


class HOI_PT_main(_HOIPanel, bpy.types.Panel):
    bl_idname = "HOI_PT_main"
    bl_label = "HOI Toolkit"

    def draw(self, context):
        layout = self.layout
        layout.operator("import_scene.hoi_result", text="Import Result", icon="IMPORT")
        row = layout.row(align=True)
        row.operator("hoi.add_hand", text="Add Hand", icon="ADD")
        row.operator_menu_enum("hoi.pose_hand", "pose", text="Pose")
        row.operator("hoi.hand_shape", text="Shape")
        if core.numpy_hand() is None:
            layout.label(text="Built-in hand model not found", icon="ERROR")


class HOI_PT_render(_HOIPanel, bpy.types.Panel):
    bl_idname = "HOI_PT_render"
    bl_label = "Render Dataset"
    bl_parent_id = "HOI_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.hoi.render
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(s, "mode")
        if s.mode == "PLANNED":
            layout.prop(s, "planned_dir")
        else:
            layout.prop(s, "output_dir")
            col = layout.column(align=True)
            col.prop(s, "frames")
            col.prop(s, "seed")
            col.prop(s, "views")
            col.prop(s, "rig")
            col = layout.column(align=True)
            col.prop(s, "width")
            col.prop(s, "height")
            col.prop(s, "samples")
            col.prop(s, "denoise")
            col = layout.column(align=True)
            col.prop(s, "clutter")
            col.prop(s, "side")
            col.prop(s, "categories")
            col = layout.column(align=True)
            col.prop(s, "fast_grasp")
            col.prop(s, "grasp_candidates")
            py, why = process.toolkit_python(getattr(prefs.get(context), "python_path", ""))
            if py is None:
                layout.label(text="Set the Toolkit Python in the preferences", icon="INFO")
        layout.prop(s, "import_first")
        layout.operator("hoi.render_dataset", icon="RENDER_ANIMATION")


class HOI_PT_reconstruct(_HOIPanel, bpy.types.Panel):
    bl_idname = "HOI_PT_reconstruct"
    bl_label = "Reconstruct"
    bl_parent_id = "HOI_PT_main"
    bl_options = {"DEFAULT_CLOSED"}

    def draw(self, context):
        s = context.scene.hoi.reconstruct
        layout = self.layout
        layout.use_property_split = True
        layout.use_property_decorate = False
        layout.prop(s, "method")
        if jobs.uses_checkpoint(s):
            layout.prop(s, "checkpoint")
        if s.method == "IHOI":
            layout.prop(s, "refine")
        if s.method == "IMAGE_ONLY":
            layout.prop(s, "prior")
            if s.prior:
                layout.prop(s, "prior_category")
        layout.prop(s, "source")
        if s.source == "SCENE":
            layout.prop(s, "wrist")
            if s.method != "SVHO":  # the wrist is found in the photos
                layout.label(text="Optional: only its hand side is used", icon="INFO")
            n = len(scene_frame.scene_cameras(context))
            layout.label(text=f"{n} camera(s) with a background image", icon="CAMERA_DATA" if n else "ERROR")
        else:
            layout.prop(s, "frame_dir")
            layout.prop(s, "views")
        layout.prop(s, "out_dir")
        layout.prop(s, "texture")
        if s.texture:
            layout.prop(s, "texture_size")
        layout.operator("hoi.reconstruct", icon="MESH_MONKEY")


class HOI_PT_job(_HOIPanel, bpy.types.Panel):
    bl_idname = "HOI_PT_job"
    bl_label = "Background Job"
    bl_parent_id = "HOI_PT_main"

    @classmethod
    def poll(cls, context):
        st = context.window_manager.hoi_job
        return st.running or bool(st.message)

    def draw(self, context):
        st = context.window_manager.hoi_job
        layout = self.layout
        if st.running:
            layout.progress(factor=st.progress, type="BAR", text=f"{st.kind}: {100 * st.progress:.0f}%")
            layout.label(text=st.message)
            layout.operator("hoi.cancel_job", icon="CANCEL")
        else:
            layout.label(text=f"{st.kind}: {st.message}")


CLASSES = (HOI_PT_main, HOI_PT_render, HOI_PT_reconstruct, HOI_PT_job)


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)


def unregister():
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
