"""The hand as an armature: 16 bones named as MANO's joints, the mesh skinned to it.

Two rigs:

- **model rig** (:func:`hand_from_model`): the built-in hand model's own numpy arrays
  (``hoi_core.hand.numpy_hand``). The mesh is stored in the rest pose with the model's skinning
  weights and the armature is *posed* with the hand parameters, so Blender's armature deformation
  reproduces the model's linear blend skinning exactly and artists can re-pose every joint.
- **joints rig** (:func:`rig_from_joints`): for any mesh with known 21 keypoints (a
  reconstruction, a MANO hand without the MANO file): bones at the stored joints, the current
  shape as the rest pose, weights from the distance to the nearest bones.

MANO's joint rotations are axis-angles about axes of the parent's rest frame, whose axes are the
world's (rest joints carry no orientation). A Blender pose bone rotates in its own rest frame
``B`` (y along the bone), so a MANO rotation ``R`` becomes the pose-bone rotation ``B^-1 R B``.
"""
from __future__ import annotations

import bpy
import mathutils
import numpy as np

from . import core

# MANO's 16 joints in kinematic order and their parents: the hand model's own definition
_skeleton = core._load("hand.skeleton")
JOINT_NAMES = tuple(_skeleton.JOINT_NAMES)
PARENTS = tuple(int(p) for p in _skeleton.PARENTS)
_KEYPOINT = {n: i for i, n in enumerate(_skeleton.KEYPOINT_NAMES)}
# position of each MANO joint in manopth's 21-keypoint order (wrist, thumb x4, index x4, ...)
JOINT_TO_KEYPOINT = tuple(_KEYPOINT[n] for n in JOINT_NAMES)
# tail of each bone: its child joint, the fingertip keypoint for distal joints, middle1 for the wrist
TAIL_KEYPOINT = tuple(
    _KEYPOINT["middle1"] if j == 0 else
    _KEYPOINT[JOINT_NAMES[PARENTS.index(j)]] if j in PARENTS else
    _KEYPOINT[JOINT_NAMES[j].rstrip("0123456789") + "_tip"]
    for j in range(len(JOINT_NAMES)))
# Rodrigues (axis-angle -> rotation matrix): the toolkit's one numpy copy
rodrigues = core._load("geometry.transforms").rodrigues
ARMATURE_KEY = "hoi_hand"  # custom property marking armatures built here


def _squeeze(a) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    return a[0] if a.ndim == 3 else a


def _with_active(context, obj, mode: str):
    """Make ``obj`` active and switch it to ``mode`` (returns the previous active object)."""
    vl = context.view_layer
    prev = vl.objects.active
    vl.objects.active = obj
    bpy.ops.object.mode_set(mode=mode)
    return prev


def build_armature(context, collection, name: str, heads, tails, track=None) -> bpy.types.Object:
    """An armature object with 16 bones (``JOINT_NAMES``) from (16,3) heads and tails.

    ``track(idblock)`` (optional) is called with every data-block created.
    """
    track = track or (lambda idb: idb)
    arm = track(bpy.data.armatures.new(name))
    arm.display_type = "OCTAHEDRAL"
    obj = track(bpy.data.objects.new(name, arm))
    collection.objects.link(obj)
    obj.show_in_front = True
    prev = _with_active(context, obj, "EDIT")
    try:
        ebones = []
        for i, jn in enumerate(JOINT_NAMES):
            eb = arm.edit_bones.new(jn)
            eb.head = mathutils.Vector(heads[i])
            tail = np.asarray(tails[i], dtype=np.float64)
            if np.linalg.norm(tail - heads[i]) < 1e-4:  # degenerate: give the bone some length
                tail = np.asarray(heads[i]) + np.array([0.0, 0.0, 0.005])
            eb.tail = mathutils.Vector(tail)
            eb.roll = 0.0
            eb.use_deform = True
            if PARENTS[i] >= 0:
                eb.parent = ebones[PARENTS[i]]
                eb.use_connect = False
            ebones.append(eb)
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        context.view_layer.objects.active = prev
    obj[ARMATURE_KEY] = 1
    return obj


def skin(mesh_obj, arm_obj, weights: np.ndarray, threshold: float = 1e-4) -> None:
    """Vertex groups (one per joint) from (V,16) weights, an Armature modifier, parent."""
    weights = np.asarray(weights, dtype=np.float64)
    for j, jn in enumerate(JOINT_NAMES):
        vg = mesh_obj.vertex_groups.new(name=jn)
        col = weights[:, j]
        idx = np.nonzero(col > threshold)[0]
        # group vertices with equal weights into one call (rigid regions have weight exactly 1)
        vals, inv = np.unique(np.round(col[idx], 6), return_inverse=True)
        for k, w in enumerate(vals):
            vg.add(idx[inv == k].tolist(), float(w), "REPLACE")
    mod = mesh_obj.modifiers.new("Armature", "ARMATURE")
    mod.object = arm_obj
    mod.use_vertex_groups = True
    mesh_obj.parent = arm_obj
    mesh_obj.matrix_parent_inverse = mathutils.Matrix.Identity(4)
    mesh_obj.matrix_basis = mathutils.Matrix.Identity(4)


def pose_armature(arm_obj, global_orient=None, hand_pose=None) -> None:
    """Pose a model rig with MANO parameters (axis-angles; None keeps that part's rotation)."""
    rots = {}
    if global_orient is not None:
        rots[0] = rodrigues(np.asarray(global_orient, dtype=np.float64).reshape(3))
    if hand_pose is not None:
        hp = np.asarray(hand_pose, dtype=np.float64).reshape(15, 3)
        for j, R in enumerate(rodrigues(hp), start=1):
            rots[j] = R
    for j, R in rots.items():
        pb = arm_obj.pose.bones[JOINT_NAMES[j]]
        B = np.array(pb.bone.matrix_local.to_3x3())
        basis = B.T @ R @ B
        pb.rotation_mode = "QUATERNION"
        pb.rotation_quaternion = mathutils.Matrix(basis.tolist()).to_quaternion()
        pb.location = (0.0, 0.0, 0.0)
        pb.scale = (1.0, 1.0, 1.0)


def read_pose(arm_obj) -> tuple[np.ndarray, np.ndarray]:
    """The MANO parameters a model rig is posed with: (global_orient (3,), hand_pose (45,)) axis-angles,
    the inverse of :func:`pose_armature`."""
    out = np.zeros((16, 3))
    for j, jn in enumerate(JOINT_NAMES):
        pb = arm_obj.pose.bones[jn]
        B = np.array(pb.bone.matrix_local.to_3x3())
        q = pb.rotation_quaternion if pb.rotation_mode == "QUATERNION" else pb.matrix_basis.to_quaternion()
        R = B @ np.array(q.to_matrix()) @ B.T
        axis, angle = mathutils.Matrix(R.tolist()).to_quaternion().to_axis_angle()
        out[j] = np.array(axis) * angle
    return out[0], out[1:].reshape(45)


def reshape_hand(context, arm_obj, betas) -> None:
    """Give a model rig (HOI Hand, or a result imported with hand parameters) new shape parameters,
    keeping its pose and placement: the bones move to the new rest joints, the skinned mesh's rest
    vertices become the new shape, and the pose is applied again. Raises RuntimeError for a rig whose
    mesh is not the model's (another vertex count, e.g. a hand split for its texture atlas)."""
    if arm_obj.get("hoi_rig") != "model":
        raise RuntimeError(f"{arm_obj.name}: not a hand rig made from the model's parameters")
    side = arm_obj.get("hoi_side", "right")
    betas = np.asarray(betas, dtype=np.float64).reshape(10)
    v0, _faces, _weights, kp0 = model_rest(side, betas)
    meshes = [c for c in arm_obj.children if c.type == "MESH" and any(
        m.type == "ARMATURE" and m.object == arm_obj for m in c.modifiers)]
    if len(meshes) != 1:
        raise RuntimeError(f"{arm_obj.name}: expected one hand mesh skinned to it, found {len(meshes)}")
    me = meshes[0].data
    if len(me.vertices) != len(v0):
        raise RuntimeError(f"{meshes[0].name}: {len(me.vertices)} vertices, the model has {len(v0)} "
                           "(a hand split for its texture cannot be reshaped)")
    go, hp = read_pose(arm_obj)
    heads = kp0[list(JOINT_TO_KEYPOINT)]
    tails = kp0[list(TAIL_KEYPOINT)]
    prev = _with_active(context, arm_obj, "EDIT")
    try:
        for i, jn in enumerate(JOINT_NAMES):
            eb = arm_obj.data.edit_bones[jn]
            eb.head = mathutils.Vector(heads[i])
            tail = np.asarray(tails[i], dtype=np.float64)
            if np.linalg.norm(tail - heads[i]) < 1e-4:
                tail = np.asarray(heads[i]) + np.array([0.0, 0.0, 0.005])
            eb.tail = mathutils.Vector(tail)
            eb.roll = 0.0
    finally:
        bpy.ops.object.mode_set(mode="OBJECT")
        context.view_layer.objects.active = prev
    me.vertices.foreach_set("co", np.ascontiguousarray(v0, dtype=np.float32).ravel())
    me.update()
    pose_armature(arm_obj, go, hp)
    arm_obj["hoi_betas"] = [float(b) for b in betas]


def model_rest(side: str, betas):
    """(rest vertices (V,3), faces, weights (V,16), keypoints21 at rest) of the built-in hand."""
    nh = core.numpy_hand()
    if nh is None:
        raise RuntimeError("the built-in hand model (hoi_core.hand.numpy_hand) is not available")
    arrays = nh.builtin_arrays(side)
    z3, z45 = np.zeros(3), np.zeros(45)
    betas = np.zeros(10) if betas is None else np.asarray(betas, dtype=np.float64)
    v, j = nh.forward_numpy(arrays, z3, z45, betas, z3)
    return _squeeze(v), np.asarray(arrays["faces"]), np.asarray(arrays["weights"]), _squeeze(j)


def model_posed(side: str, global_orient, hand_pose, betas, transl):
    """(vertices, keypoints21) of the built-in hand for the given parameters (world, metres)."""
    nh = core.numpy_hand()
    arrays = nh.builtin_arrays(side)
    v, j = nh.forward_numpy(arrays, np.asarray(global_orient, float), np.asarray(hand_pose, float),
                            np.asarray(betas, float), np.asarray(transl, float))
    return _squeeze(v), _squeeze(j)


def hand_from_model(context, collection, mesh_factory, name: str, side: str, global_orient,
                    hand_pose, betas, transl, track=None):
    """A model rig posed with the parameters. ``mesh_factory(name, vertices, faces)`` makes the
    mesh object (linked into ``collection``). Returns (armature object, mesh object)."""
    v0, faces, weights, kp0 = model_rest(side, betas)
    heads = kp0[list(JOINT_TO_KEYPOINT)]
    tails = kp0[list(TAIL_KEYPOINT)]
    arm_obj = build_armature(context, collection, name, heads, tails, track)
    arm_obj.matrix_world = mathutils.Matrix.Translation(mathutils.Vector(np.asarray(transl, float)))
    mesh_obj = mesh_factory(f"{name} mesh", v0, faces)
    skin(mesh_obj, arm_obj, weights)
    pose_armature(arm_obj, global_orient, hand_pose)
    arm_obj["hoi_rig"] = "model"
    arm_obj["hoi_side"] = side
    arm_obj["hoi_betas"] = [float(b) for b in np.asarray(betas, float)]
    return arm_obj, mesh_obj


def _segment_distances(points, heads, tails) -> np.ndarray:
    """(N,B) distances from points to bone segments."""
    ab = tails - heads                                   # (B,3)
    ap = points[:, None, :] - heads[None]                # (N,B,3)
    t = np.clip((ap * ab[None]).sum(-1) / np.maximum((ab * ab).sum(-1), 1e-12)[None], 0.0, 1.0)
    closest = heads[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None, :] - closest, axis=-1)


def nearest_bone_weights(vertices, heads, tails, falloff: float = 0.004, keep: int = 3) -> np.ndarray:
    """(V,16) smooth weights from the distance to the nearest bones (``keep`` nearest, exp falloff)."""
    d = _segment_distances(np.asarray(vertices, float), np.asarray(heads, float), np.asarray(tails, float))
    w = np.exp(-(d - d.min(axis=1, keepdims=True)) / falloff)
    if keep < w.shape[1]:
        cut = np.sort(w, axis=1)[:, -keep][:, None]
        w = np.where(w >= cut, w, 0.0)
    w[w < 1e-3] = 0.0
    return w / w.sum(axis=1, keepdims=True)


def rig_from_joints(context, collection, mesh_obj, name: str, joints21, track=None):
    """A joints rig for an existing mesh object (world coordinates, identity transforms)."""
    kp = np.asarray(joints21, dtype=np.float64)
    heads = kp[list(JOINT_TO_KEYPOINT)]
    tails = kp[list(TAIL_KEYPOINT)]
    arm_obj = build_armature(context, collection, name, heads, tails, track)
    verts = np.empty(len(mesh_obj.data.vertices) * 3)
    mesh_obj.data.vertices.foreach_get("co", verts)
    skin(mesh_obj, arm_obj, nearest_bone_weights(verts.reshape(-1, 3), heads, tails))
    arm_obj["hoi_rig"] = "joints"
    return arm_obj


def joint_positions(arm_obj) -> np.ndarray:
    """(16,3) world positions of the posed joints (bone heads), MANO order."""
    M = np.array(arm_obj.matrix_world)
    out = []
    for jn in JOINT_NAMES:
        h = np.array(arm_obj.pose.bones[jn].head)
        out.append(M[:3, :3] @ h + M[:3, 3])
    return np.array(out)


def wrist_frame(arm_obj) -> np.ndarray:
    """``wTh`` (4x4) of a hand armature with MANO-named bones, in its current pose.

    The hand frame is built from the rest joints as ``hoi_core.hand.frames.mTh`` does (origin at
    the wrist, x toward middle1, z dorsal: ``s * x × (index1 − ring1)``, s = −1 for a left hand)
    and moved with the wrist bone's pose and the armature object: for the built-in model rig this
    is the model's ``wTh``; for a joints rig (rest = the stored shape) it is the frame of the
    stored joints.
    """
    from .camera import rigid

    bones = arm_obj.data.bones
    missing = [n for n in ("wrist", "index1", "middle1", "ring1") if n not in bones]
    if missing:
        raise ValueError(f"armature {arm_obj.name!r} has no bone(s) {', '.join(missing)} "
                         "(a hand rig has MANO's joint names)")
    J = {n: np.array(bones[n].head_local, dtype=np.float64) for n in ("wrist", "index1", "middle1", "ring1")}
    s = -1.0 if arm_obj.get("hoi_side", "right") == "left" else 1.0
    x = J["middle1"] - J["wrist"]
    x /= np.linalg.norm(x)
    z = s * np.cross(x, J["index1"] - J["ring1"])
    z -= x * (z @ x)
    z /= np.linalg.norm(z)
    rest = np.eye(4)
    rest[:3, 0], rest[:3, 1], rest[:3, 2], rest[:3, 3] = x, np.cross(z, x), z, J["wrist"]
    pb = arm_obj.pose.bones["wrist"]
    moved = np.array(pb.matrix) @ np.linalg.inv(np.array(bones["wrist"].matrix_local))
    return rigid(np.array(arm_obj.matrix_world) @ moved @ rest)
