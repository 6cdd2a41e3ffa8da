"""iHOI at CPU scale (Ye et al., thesis ch. 4): object SDF from image crops, conditioned on the hand.

For a query point x in the hand frame h (docs/hand.md) and one or more views (crop, crop intrinsics,
``cTh``):

1. **Image features.** Each view's crop around the projected hand-frame grid
   (:func:`hoi_core.models.svho.crop_to_grid`, the same crops as SVHO) goes through the project's
   ResNet-18 (:mod:`hoi_core.models.resnet`; loads torchvision-format weights). The stages in
   ``feat_layers`` are sampled bilinearly at x's projection and reduced to ``feat_dim`` by a linear
   layer; a global feature (the last stage, average-pooled, linear) is **added** (as iHOI's encoder).
2. **Fusion over views** (beyond iHOI, PIFu-style): the mean and the max of the per-view features,
   each view weighted by its visibility at x — inside the crop and not covered by a distractor
   (1 − p(distractor) of the model's own mask head, floored at ``vis_eps``). One view: mean = max.
3. **Articulation embedding** (``embed``): ``joints`` — x in the frame of each of the 16 joints
   (:func:`hoi_core.hand.embedding.joint_frame_coords`, 48 numbers, iHOI's choice); ``theta`` — the raw
   45-D pose (the thesis's ablation); ``none``. Plus the sinusoidal encoding of x's normalised position.
4. **Decoder**: an MLP (``layers`` × ``hidden``, ReLU, the input concatenated again before layer
   ``skip``), output ``trunc · tanh(·)``: an SDF in metres clamped to ±``trunc``.

Loss: L1 between predicted and ground-truth SDF, both clamped to ±trunc and divided by it (iHOI's
released loss; the thesis's eikonal term is not in its ``step()`` either), plus ``mask_weight`` × the
cross-entropy of a 4-class mask head (background/table, hand, object, distractor) on stages 1–2.

Checkpoint kind ``ihoi`` (safetensors + JSON config, :mod:`hoi_core.models.checkpoint`); the metadata
names the input signature (crop size, embedding, mask classes), checked on load.
"""
from __future__ import annotations

import torch
import torch.nn as nn
import torch.nn.functional as F

from hoi_core.errors import InputError
from hoi_core.hand.embedding import N_JOINTS, positional_encoding, pe_dim
from hoi_core.models.configs import IHOIConfig, ihoi_config, to_dict
from hoi_core.models.resnet import IMAGENET_MEAN, IMAGENET_STD, ResNet18
from hoi_core.models.svho import project, remap_mask

KIND = "ihoi"
MASK_CLASSES = ("background", "hand", "object", "distractor")
EMBED_DIMS = {"joints": 3 * N_JOINTS, "theta": 45, "none": 0}


def remap_mask4(mask):
    """Renderer labels (0 bg, 1 hand, 2 object, 3 distractor, 4 table) → the 4 mask classes (table → 0)."""
    return remap_mask(mask, keep=(1, 2, 3))


class IHOI(nn.Module):
    kind = KIND

    def __init__(self, cfg: IHOIConfig | dict | str = "cpu"):
        super().__init__()
        if not isinstance(cfg, IHOIConfig):
            cfg = ihoi_config(cfg)
        self.cfg = cfg.validate()
        self.backbone = ResNet18(cfg.resnet_width)
        ch = self.backbone.channels
        self.reduce = nn.Linear(sum(ch[l - 1] for l in cfg.feat_layers), cfg.feat_dim)
        self.glob = nn.Linear(ch[max(cfg.feat_layers) - 1], cfg.feat_dim)
        self.d_in = 2 * cfg.feat_dim + pe_dim(cfg.pe_freqs) + EMBED_DIMS[cfg.embed]
        lin = []
        for i in range(cfg.layers):
            cin = self.d_in if i == 0 else cfg.hidden + (self.d_in if i == cfg.skip else 0)
            lin.append(nn.Linear(cin, cfg.hidden))
        self.mlp = nn.ModuleList(lin)
        self.out = nn.Linear(cfg.hidden, 1)
        nn.init.zeros_(self.out.bias)
        self.mask_head = nn.Sequential(nn.Conv2d(ch[0] + ch[1], 32, 3, padding=1), nn.ReLU(),
                                       nn.Conv2d(32, len(MASK_CLASSES), 1))
        self.register_buffer("img_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("img_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("center", torch.tensor(cfg.grid_center, dtype=torch.float32), persistent=False)

    # -- image side --------------------------------------------------------------------------------
    def encode(self, image: torch.Tensor) -> dict:
        """image (N, 3, S, S) in [0, 1] → {"feats": stage maps, "glob" (N, feat_dim), "mask_small"}."""
        S = self.cfg.image_size
        if image.ndim != 4 or image.shape[1:] != (3, S, S):
            raise InputError(f"ihoi: image crops must be (N, 3, {S}, {S}), got {tuple(image.shape)}")
        x = (image - self.img_mean) / self.img_std
        feats = self.backbone(x, upto=max(max(self.cfg.feat_layers), 2))
        glob = self.glob(feats[max(self.cfg.feat_layers) - 1].mean((-2, -1)))
        m1 = feats[0]
        m2 = F.interpolate(feats[1], size=m1.shape[-2:], mode="bilinear", align_corners=False)
        return {"feats": feats, "glob": glob, "mask_small": self.mask_head(torch.cat([m1, m2], 1))}

    def mask_logits(self, enc: dict) -> torch.Tensor:
        S = self.cfg.image_size
        return F.interpolate(enc["mask_small"], size=(S, S), mode="bilinear", align_corners=False)

    def view_features(self, enc: dict, K: torch.Tensor, cTh: torch.Tensor, points: torch.Tensor):
        """Per-view pixel-aligned features of points (N, P, 3) (hand frame) → (f (N, P, C), w (N, P))."""
        S = self.cfg.image_size
        uv, z = project(points, cTh.to(points.dtype), K.to(points.dtype))
        g = torch.stack([uv[..., 0] / S * 2 - 1, uv[..., 1] / S * 2 - 1], -1)[:, :, None]   # (N, P, 1, 2)
        samp = [F.grid_sample(enc["feats"][l - 1], g, mode="bilinear", padding_mode="zeros",
                              align_corners=False)[..., 0] for l in self.cfg.feat_layers]
        f = self.reduce(torch.cat(samp, 1).transpose(1, 2)) + enc["glob"][:, None]
        inside = ((g[:, :, 0].abs() <= 1).all(-1) & (z > 0)).to(f.dtype)
        p = F.grid_sample(enc["mask_small"].softmax(1), g, mode="bilinear", padding_mode="border",
                          align_corners=False)[..., 0]                                      # (N, 4, P)
        vis = self.cfg.vis_eps + (1.0 - self.cfg.vis_eps) * (1.0 - p[:, MASK_CLASSES.index("distractor")])
        return f, inside * vis

    @staticmethod
    def fuse(f: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """Views (B, V, P, C) with weights (B, V, P) (0 = unseen or padding) → (B, P, 2C): weighted
        mean and max over the views that see the point (zeros where none does)."""
        ws = w.sum(1)
        mean = (f * w[..., None]).sum(1) / ws.clamp_min(1e-6)[..., None]
        seen = w > 0
        mx = torch.where(seen[..., None], f, torch.full_like(f, -1e4)).max(1).values
        mx = torch.where(seen.any(1)[..., None], mx, torch.zeros_like(mx))
        return torch.cat([mean, mx], -1)

    # -- decoder -----------------------------------------------------------------------------------
    def condition(self, points: torch.Tensor, hand=None, hand_pose: torch.Tensor | None = None):
        """The articulation input (B, P, E) for ``cfg.embed``: ``hand`` is the hand-frame HandOutput
        (:func:`hoi_core.hand.embedding.hand_frame_output`) for ``joints``, ``hand_pose`` (B, 45) for ``theta``."""
        B, P, _ = points.shape
        if self.cfg.embed == "joints":
            from hoi_core.hand.embedding import embed_points
            if hand is None:
                raise InputError("ihoi (embed joints): needs the hand's joint frames")
            return embed_points(points, hand)
        if self.cfg.embed == "theta":
            if hand_pose is None:
                raise InputError("ihoi (embed theta): needs the 45-D hand pose")
            return hand_pose.to(points.dtype)[:, None].expand(B, P, 45)
        return points.new_zeros(B, P, 0)

    def decode(self, feat: torch.Tensor, points: torch.Tensor, cond: torch.Tensor) -> torch.Tensor:
        """feat (B, P, 2C), points (B, P, 3) hand frame, cond (B, P, E) → SDF (B, P) metres in ±trunc."""
        pos = (points - self.center.to(points.dtype)) / (self.cfg.grid_side / 2)
        x0 = torch.cat([feat, positional_encoding(pos, self.cfg.pe_freqs), cond], -1)
        h = x0
        for i, layer in enumerate(self.mlp):
            if i == self.cfg.skip:
                h = torch.cat([h, x0], -1)
            h = F.relu(layer(h))
        return self.cfg.trunc * torch.tanh(self.out(h)[..., 0])

    def forward(self, images, K, cTh, view_valid, points, hand=None, hand_pose=None) -> dict:
        """images (B, V, 3, S, S), K (B, V, 3, 3) crop intrinsics, cTh (B, V, 4, 4), view_valid (B, V)
        bool, points (B, P, 3) hand frame → {"sdf" (B, P), "mask_logits" (N, 4, S, S) of the N valid views
        in (b, v) order, "weights" (B, V, P), "views" (N,) their flat indices b·V + v}."""
        B, V = images.shape[:2]
        P = points.shape[1]
        sel = view_valid.flatten().nonzero().flatten()          # only real views go through the network
        if sel.numel() == 0:
            raise InputError("ihoi: no valid view in the batch")
        enc = self.encode(images.flatten(0, 1)[sel])
        pts = points[sel // V]
        f, w = self.view_features(enc, K.flatten(0, 1)[sel], cTh.flatten(0, 1)[sel], pts)
        f_all = f.new_zeros(B * V, P, f.shape[-1]).index_copy(0, sel, f)
        w_all = w.new_zeros(B * V, P).index_copy(0, sel, w)
        feat = self.fuse(f_all.view(B, V, P, -1), w_all.view(B, V, P))
        sdf = self.decode(feat, points, self.condition(points, hand, hand_pose))
        return {"sdf": sdf, "mask_logits": self.mask_logits(enc), "weights": w_all.view(B, V, P), "views": sel}

    def loss(self, out: dict, sdf_gt: torch.Tensor, masks: torch.Tensor | None = None):
        """L1 on the clamped SDF (+ mask CE; ``masks`` (B·V, S, S) renderer-remapped labels of every view
        slot, only the valid views' are used)."""
        t = self.cfg.trunc
        l_sdf = (out["sdf"] / t - sdf_gt.clamp(-t, t) / t).abs().mean()
        total, logs = l_sdf, {"l1_sdf": float(l_sdf.detach())}
        if masks is not None and self.cfg.mask_weight > 0:
            l_m = F.cross_entropy(out["mask_logits"], masks[out["views"]])
            total = total + self.cfg.mask_weight * l_m
            logs["ce_mask"] = float(l_m.detach())
        with torch.no_grad():
            logs["sign_acc"] = float(((out["sdf"] < 0) == (sdf_gt < 0)).float().mean())
        return total, logs

    # -- checkpoint --------------------------------------------------------------------------------
    def signature(self) -> dict:
        return {"input": f"rgb crop {self.cfg.image_size}² around the hand-frame grid",
                "embed": self.cfg.embed, "mask_classes": list(MASK_CLASSES), "sdf": f"metres, ±{self.cfg.trunc}"}

    def save(self, path, info: dict | None = None) -> None:
        from hoi_core.models.checkpoint import save_checkpoint
        info = dict(info or {})
        info["signature"] = self.signature()
        save_checkpoint(path, KIND, to_dict(self.cfg), dict(self.state_dict()), info)

    @classmethod
    def load(cls, path) -> tuple["IHOI", dict]:
        from hoi_core.models.checkpoint import load_checkpoint
        meta, tensors = load_checkpoint(path, kind=KIND)
        model = cls(ihoi_config(meta["config"]))
        sig = meta.get("info", {}).get("signature", {})
        if sig.get("mask_classes") not in (None, list(MASK_CLASSES)):
            raise InputError(f"checkpoint {path}: mask classes {sig['mask_classes']}, this code expects "
                             f"{list(MASK_CLASSES)}")
        try:
            model.load_state_dict(tensors, strict=True)
        except RuntimeError as e:
            raise InputError(f"checkpoint {path}: tensors do not match the iHOI config "
                             f"({str(e).splitlines()[0]})") from None
        return model.eval(), meta

__all__ = ["IHOI", "KIND", "MASK_CLASSES", "remap_mask4", "project"]
