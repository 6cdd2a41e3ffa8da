"""Add > Mesh > HOI Hand (pose presets, 10 shape sliders) and re-posing a hand rig with presets."""
from __future__ import annotations

import bpy
import numpy as np
from bpy.props import EnumProperty, FloatVectorProperty

from .. import core, importer, rig

_FALLBACK_POSES = ("flat",)
_POSE_ITEMS: list = []  # Blender keeps only references to enum items: hold them here


def pose_items(self=None, context=None):
    mod = core.poses()
    names = tuple(mod.PRESETS) if mod is not None else _FALLBACK_POSES
    if not _POSE_ITEMS or tuple(i[0] for i in _POSE_ITEMS) != names:
        _POSE_ITEMS[:] = [(n, n.capitalize(), f"The '{n}' pose preset") for n in names]
    return _POSE_ITEMS


def preset_pose(name: str, side: str) -> np.ndarray:
    mod = core.poses()
    if mod is None:
        return np.zeros(45)
    if hasattr(mod, "preset"):
        return np.asarray(mod.preset(name, side), dtype=np.float64)
    return np.asarray(mod.PRESETS[name], dtype=np.float64)


def beta_names() -> tuple:
    nh = core.numpy_hand()
    names = getattr(nh, "BETA_NAMES", None)
    return tuple(names) if names else tuple(f"shape {i}" for i in range(10))


class HOI_OT_add_hand(bpy.types.Operator):
    """Add the built-in parametric hand, rigged with MANO's 16 joints"""

    bl_idname = "hoi.add_hand"
    bl_label = "HOI Hand"
    bl_options = {"REGISTER", "UNDO"}

    side: EnumProperty(name="Side", items=[("right", "Right", ""), ("left", "Left", "")], default="right")
    pose: EnumProperty(name="Pose", items=pose_items)
    betas: FloatVectorProperty(name="Shape", size=10, default=(0.0,) * 10, min=-5.0, max=5.0,
                               soft_min=-3.0, soft_max=3.0,
                               description="Shape parameters of the built-in hand (one standard deviation each)")

    @classmethod
    def poll(cls, context):
        return core.numpy_hand() is not None and context.mode == "OBJECT"

    def execute(self, context):
        created = importer._Created()
        try:
            coll = context.collection or context.scene.collection
            mat = importer.make_material("HOI hand skin", None, importer.SKIN, False, created)

            def factory(name, v, f):
                me = importer.mesh_data(name, v, f, None, created)
                me.materials.append(mat)
                obj = created.add(bpy.data.objects.new(name, me))
                coll.objects.link(obj)
                obj["hoi_part"] = "hand"
                return obj

            pose = preset_pose(self.pose, self.side)
            arm, mesh = rig.hand_from_model(context, coll, factory, "HOI Hand", self.side, np.zeros(3), pose,
                                            np.asarray(self.betas, dtype=np.float64),
                                            np.asarray(context.scene.cursor.location), track=created.add)
        except Exception as e:
            created.remove_all()
            self.report({"ERROR"}, f"Could not add the hand: {type(e).__name__}: {e}")
            return {"CANCELLED"}
        for o in context.selected_objects:
            o.select_set(False)
        arm.select_set(True)
        context.view_layer.objects.active = arm
        return {"FINISHED"}

    def draw(self, context):
        layout = self.layout
        layout.prop(self, "side")
        layout.prop(self, "pose")
        col = layout.column(align=True)
        col.label(text="Shape")
        for i, n in enumerate(beta_names()):
            col.prop(self, "betas", index=i, text=n)


def _hand_rig(context):
    obj = context.active_object
    if obj is not None and obj.type == "MESH" and obj.parent is not None and obj.parent.get(rig.ARMATURE_KEY):
        obj = obj.parent
    if obj is not None and obj.type == "ARMATURE" and obj.get("hoi_rig") == "model":
        return obj
    return None


class HOI_OT_pose_hand(bpy.types.Operator):
    """Pose the active HOI hand's fingers with a preset (keeps the wrist rotation)"""

    bl_idname = "hoi.pose_hand"
    bl_label = "Pose Hand"
    bl_options = {"REGISTER", "UNDO"}

    pose: EnumProperty(name="Pose", items=pose_items)

    @classmethod
    def poll(cls, context):
        return _hand_rig(context) is not None

    def execute(self, context):
        arm = _hand_rig(context)
        rig.pose_armature(arm, None, preset_pose(self.pose, arm.get("hoi_side", "right")))
        context.view_layer.update()
        return {"FINISHED"}


class HOI_OT_hand_shape(bpy.types.Operator):
    """Change the active HOI hand's shape parameters (keeps its pose and placement)"""

    bl_idname = "hoi.hand_shape"
    bl_label = "Hand Shape"
    bl_options = {"REGISTER", "UNDO"}

    betas: FloatVectorProperty(name="Shape", size=10, default=(0.0,) * 10, min=-5.0, max=5.0,
                               soft_min=-3.0, soft_max=3.0,
                               description="Shape parameters of the built-in hand (one standard deviation each)")

    @classmethod
    def poll(cls, context):
        return core.numpy_hand() is not None and context.mode == "OBJECT" and _hand_rig(context) is not None

    def invoke(self, context, event):
        arm = _hand_rig(context)
        old = list(arm.get("hoi_betas", [0.0] * 10))
        if len(old) == 10:
            self.betas = [float(b) for b in old]
        return context.window_manager.invoke_props_dialog(self)

    def execute(self, context):
        arm = _hand_rig(context)
        try:
            rig.reshape_hand(context, arm, np.asarray(self.betas, dtype=np.float64))
        except RuntimeError as e:
            self.report({"ERROR"}, f"Could not change the hand's shape: {e}")
            return {"CANCELLED"}
        context.view_layer.update()
        return {"FINISHED"}

    def draw(self, context):
        col = self.layout.column(align=True)
        for i, n in enumerate(beta_names()):
            col.prop(self, "betas", index=i, text=n)


def menu_add(self, context):
    self.layout.operator(HOI_OT_add_hand.bl_idname, text="HOI Hand", icon="VIEW_PAN")


CLASSES = (HOI_OT_add_hand, HOI_OT_pose_hand, HOI_OT_hand_shape)


def register():
    for c in CLASSES:
        bpy.utils.register_class(c)
    bpy.types.VIEW3D_MT_mesh_add.append(menu_add)


def unregister():
    bpy.types.VIEW3D_MT_mesh_add.remove(menu_add)
    for c in reversed(CLASSES):
        bpy.utils.unregister_class(c)
