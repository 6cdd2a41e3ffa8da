"""``HandModel``: a differentiable, batched MANO-compatible hand layer in torch.

    model = HandModel.builtin("right")          # or HandModel.from_mano("MANO_RIGHT.pkl")
    out = model(global_orient=(B,3), hand_pose=(B,45), betas=(B,10), transl=(B,3))
    out.vertices (B,V,3), out.joints (B,21,3) in metres (manopth order), model.faces (F,3) int64

It holds the same arrays as :mod:`hoi_core.hand.numpy_hand` and computes the same thing:
shape blend, optional pose correctives (MANO's posedirs), forward kinematics over MANO's
kinematic tree (rotations at the joints, the root rotation about the wrist), linear blend
skinning, then the translation.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from hoi_core.hand import skeleton
from hoi_core.hand.numpy_hand import N_BETAS


@dataclass
class HandOutput:
    vertices: torch.Tensor         # (B,V,3)
    joints: torch.Tensor           # (B,21,3) manopth order
    joints16: torch.Tensor         # (B,16,3) MANO kinematic order
    transforms: torch.Tensor       # (B,16,4,4) world transform of each joint frame (rest-relative)
    full_pose: torch.Tensor        # (B,48) global_orient + hand_pose


def rodrigues(r: torch.Tensor) -> torch.Tensor:
    """Axis-angle (...,3) -> rotation matrices (...,3,3); smooth at zero."""
    theta = torch.sqrt((r * r).sum(-1, keepdim=True) + 1e-16)
    k = r / theta
    kx, ky, kz = k.unbind(-1)
    z = torch.zeros_like(kx)
    K = torch.stack([z, -kz, ky, kz, z, -kx, -ky, kx, z], -1).reshape(r.shape[:-1] + (3, 3))
    s = torch.sin(theta)[..., None]
    c = torch.cos(theta)[..., None]
    eye = torch.eye(3, dtype=r.dtype, device=r.device)
    return eye + s * K + (1.0 - c) * (K @ K)


def _levels(parents):
    depth = np.zeros(len(parents), dtype=int)
    for j in range(1, len(parents)):
        depth[j] = depth[parents[j]] + 1
    return [np.nonzero(depth == d)[0] for d in range(1, depth.max() + 1)]


class HandModel(nn.Module):
    """MANO-compatible hand layer (see module docstring)."""

    def __init__(self, arrays: dict, name: str = "builtin", dtype=torch.float32):
        super().__init__()
        self.name = name
        self.side = arrays.get("side", "right")
        self.arrays = arrays
        f = lambda a: torch.tensor(np.array(a), dtype=dtype)  # noqa: E731
        V = len(arrays["template"])
        self.register_buffer("template", f(arrays["template"]))
        self.register_buffer("shapedirs", f(np.asarray(arrays["shapedirs"]).reshape(V * 3, -1).T))
        self.register_buffer("joints_template", f(arrays["joints_template"]))
        self.register_buffer("joint_shapedirs",
                             f(np.asarray(arrays["joint_shapedirs"]).reshape(48, -1).T))
        self.register_buffer("weights", f(arrays["weights"]))
        pd = arrays.get("posedirs")
        self.register_buffer("posedirs", None if pd is None else
                             f(np.asarray(pd).reshape(V * 3, -1).T))
        self.parents = np.array(arrays["parents"], dtype=np.int64)
        self._levels = _levels(self.parents)
        self.tips = np.array(arrays["tips"], dtype=np.int64)
        self.faces = np.asarray(arrays["faces"], dtype=np.int64)
        self.faces_closed = np.asarray(arrays.get("faces_closed", arrays["faces"]), dtype=np.int64)
        self.pca = arrays.get("pca")  # PosePCA or None (MANO's hands_components)
        self._kp = torch.as_tensor(skeleton.KEYPOINTS_FROM_JOINTS_AND_TIPS)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def builtin(cls, side: str = "right", dtype=torch.float32) -> "HandModel":
        """The built-in procedural hand (no files needed)."""
        from hoi_core.hand.numpy_hand import builtin_arrays
        return cls(builtin_arrays(side), name="builtin", dtype=dtype)

    @classmethod
    def from_mano(cls, path, dtype=torch.float32) -> "HandModel":
        """A MANO model file (MANO_RIGHT.pkl / MANO_LEFT.pkl), read without chumpy."""
        from hoi_core.hand.mano import load_mano_arrays
        return cls(load_mano_arrays(path), name="mano", dtype=dtype)

    @property
    def num_vertices(self) -> int:
        return int(self.template.shape[0])

    # ------------------------------------------------------------------ forward
    def _inputs(self, global_orient, hand_pose, betas, transl):
        given = [x for x in (global_orient, hand_pose, betas, transl) if x is not None]
        B = given[0].shape[0] if given else 1
        dt, dev = self.template.dtype, self.template.device

        def get(x, n, name):
            if x is None:
                return torch.zeros(B, n, dtype=dt, device=dev)
            if x.ndim != 2 or x.shape != (B, n):
                raise ValueError(f"{name} must have shape ({B},{n}), got {tuple(x.shape)}")
            return x.to(dt)
        return (B, get(global_orient, 3, "global_orient"), get(hand_pose, 45, "hand_pose"),
                get(betas, N_BETAS, "betas"), get(transl, 3, "transl"))

    def forward(self, global_orient=None, hand_pose=None, betas=None, transl=None) -> HandOutput:
        B, go, hp, be, tr = self._inputs(global_orient, hand_pose, betas, transl)
        V = self.num_vertices
        v = self.template + (be @ self.shapedirs).view(B, V, 3)
        J = self.joints_template + (be @ self.joint_shapedirs).view(B, 16, 3)
        full = torch.cat([go, hp], 1)
        R = rodrigues(full.view(B, 16, 3))
        if self.posedirs is not None:
            eye = torch.eye(3, dtype=R.dtype, device=R.device)
            v = v + ((R[:, 1:] - eye).reshape(B, 135) @ self.posedirs).view(B, V, 3)
        Rg_t, tg_t = self._fk(R, J)  # forward kinematics, one tree level at a time
        t_rest = tg_t - (Rg_t @ J[..., None])[..., 0]
        # linear blend skinning: one (V,16) x (B,16,12) product blends all joint transforms,
        # then one batched 3x3 product per vertex (no 4x4 homogeneous matrices)
        A = torch.cat([Rg_t, t_rest[..., None]], -1).reshape(B, 16, 12)
        T = (self.weights @ A).view(B, V, 3, 4)
        verts = (T[..., :3] @ v[..., None])[..., 0] + T[..., 3] + tr[:, None]
        joints16 = tg_t + tr[:, None]
        joints = torch.cat([joints16, verts[:, self.tips]], 1)[:, self._kp.to(verts.device)]
        transforms = torch.zeros(B, 16, 4, 4, dtype=v.dtype, device=v.device)
        transforms[:, :, :3, :3] = Rg_t
        transforms[:, :, :3, 3] = t_rest + tr[:, None]
        transforms[:, :, 3, 3] = 1.0
        return HandOutput(verts, joints, joints16, transforms, full)

    def keypoints(self, hand_pose, betas=None):
        """(B,16,3) joints and (B,21,3) keypoints without skinning the whole mesh (zero root pose).

        Skins only the five fingertip vertices; used by fitting loops (same values as forward()).
        """
        B = hand_pose.shape[0]
        dt = self.template.dtype
        be = torch.zeros(B, N_BETAS, dtype=dt, device=hand_pose.device) if betas is None else betas
        J = self.joints_template + (be @ self.joint_shapedirs).view(B, 16, 3)
        tips = torch.as_tensor(self.tips, device=hand_pose.device)
        V = self.num_vertices
        idx = (tips[:, None] * 3 + torch.arange(3, device=tips.device)).reshape(-1)
        v = self.template[tips] + (be @ self.shapedirs[:, idx]).view(B, 5, 3)
        full = torch.cat([torch.zeros(B, 3, dtype=dt, device=hand_pose.device), hand_pose], 1)
        R = rodrigues(full.view(B, 16, 3))
        if self.posedirs is not None:
            eye = torch.eye(3, dtype=R.dtype, device=R.device)
            v = v + ((R[:, 1:] - eye).reshape(B, 135) @ self.posedirs[:, idx]).view(B, 5, 3)
        Rg_t, tg_t = self._fk(R, J)
        t_rest = tg_t - (Rg_t @ J[..., None])[..., 0]
        w = self.weights[tips]                                     # (5,16)
        Rv = torch.einsum("tj,bjik->btik", w, Rg_t)
        tv = torch.einsum("tj,bji->bti", w, t_rest)
        vt = (Rv @ v[..., None])[..., 0] + tv
        del V
        return tg_t, torch.cat([tg_t, vt], 1)[:, self._kp.to(vt.device)]

    def _fk(self, R, J):
        B = R.shape[0]
        rel = J.clone()
        rel[:, 1:] = J[:, 1:] - J[:, self.parents[1:]]
        Rg_t = R.new_empty(B, 16, 3, 3)
        tg_t = J.new_empty(B, 16, 3)
        Rg_t[:, 0], tg_t[:, 0] = R[:, 0], J[:, 0]
        for lvl in self._levels:
            p = self.parents[lvl]
            Rp = Rg_t[:, p]
            Rg_t[:, lvl] = Rp @ R[:, lvl]
            tg_t[:, lvl] = tg_t[:, p] + (Rp @ rel[:, lvl, :, None])[..., 0]
        return Rg_t, tg_t

    def rest_joints(self, betas=None) -> torch.Tensor:
        """(B,16,3) rest-pose joints for ``betas`` (B,10) (None: zeros, B=1)."""
        if betas is None:
            betas = torch.zeros(1, N_BETAS, dtype=self.template.dtype,
                                device=self.template.device)
        B = betas.shape[0]
        return self.joints_template + (betas.to(self.template.dtype)
                                       @ self.joint_shapedirs).view(B, 16, 3)
