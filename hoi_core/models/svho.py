"""SVHO per-view classifier (SVHO §3.2): image → (8, 8, 8, K) codebook-index logits for hand and object.

One view: the RGB crop around the hand-frame grid (:func:`crop_to_grid`), its crop intrinsics K and the
camera-from-hand transform ``cTh``.

1. A ResNet-18 (:mod:`hoi_core.models.resnet`) gives feature maps at strides 4/8/16(/32).
2. Pixel-aligned features: a (n·q)³ point grid in the hand frame (q = ``points_per_patch`` sub-points per
   latent cell, cell-centred like :class:`hoi_core.geometry.grid.GridSpec`) is projected with ``cTh`` and
   K; each stage's map is sampled bilinearly (``grid_sample``, pixel (u, v) covers [u, u+1)), the samples
   are concatenated and reduced by a linear layer. Each point also gets its normalised hand-frame
   position, its normalised camera depth and an in-image flag.
3. A 3D conv head pools the points to the n³ latent cells (stride q) and mixes them; one 1×1×1 conv per
   part gives K logits per cell.
4. An auxiliary 2D head predicts a hand-object mask (0 background, 1 hand, 2 object; the renderer's
   labels 3 distractor and 4 table count as background). Sampled at the same points and pooled per
   cell, it weights the views in the ``mask`` fusion.

Loss: the paper's weighted cross-entropy, the empty-space index (index 0, see
:meth:`hoi_core.models.pvqvae.PVQVAE.canonicalise_empty_code`) weighted 0.25 and every other index 0.75,
plus ``mask_weight`` × the mask cross-entropy.

Fusion over views (:func:`fuse`): ``mean`` (Eq. 3), ``confidence`` (per cell, each view weighted by
1 − H/log K, H its prediction's entropy), ``mask`` (per cell, each view weighted by ε + the predicted
probability that the cell projects onto the part: a view where a distractor or the hand hides the
object counts less).
"""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from hoi_core.data.format import LABELS
from hoi_core.errors import InputError
from hoi_core.geometry.grid import HAND_GRID_CENTER, HAND_GRID_SIDE
from hoi_core.models.configs import SVHOConfig, svho_config, to_dict
from hoi_core.models.pvqvae import PVQVAE
from hoi_core.models.resnet import IMAGENET_MEAN, IMAGENET_STD, ResNet18

KIND = "svho"
FUSIONS = ("mean", "confidence", "mask")
MASK_CLASSES = 3  # background, hand, object
PART_MASK_LABEL = {"hand": 1, "object": 2}


# ------------------------------------------------------------------------------------------------
# geometry helpers

def cell_points_h(n: int, q: int, center, side) -> torch.Tensor:
    """(n·q)³ cell-centred points of the hand-frame grid cube, (P, 3) metres in C order [i, j, k]."""
    r = n * q
    c = (torch.arange(r, dtype=torch.float32) + 0.5) / r - 0.5
    x, y, z = torch.meshgrid(c, c, c, indexing="ij")
    p = torch.stack([x, y, z], -1).reshape(-1, 3) * float(side)
    return p + torch.tensor(center, dtype=torch.float32)


def project(points_h: torch.Tensor, cTh: torch.Tensor, K: torch.Tensor):
    """points (P, 3) or (B, P, 3) hand frame, cTh (B, 4, 4), K (B, 3, 3) → uv (B, P, 2) pixels, z (B, P) metres."""
    ph = points_h if points_h.ndim == 3 else points_h[None]
    pc = ph @ cTh[:, :3, :3].transpose(1, 2) + cTh[:, None, :3, 3]
    z = pc[..., 2]
    uvw = pc @ K.transpose(1, 2)
    uv = uvw[..., :2] / uvw[..., 2:3].clamp_min(1e-6)
    return uv, z


def crop_to_grid(image: np.ndarray, K: np.ndarray, cTh: np.ndarray, size: int,
                 center=HAND_GRID_CENTER, side: float = HAND_GRID_SIDE, mask: np.ndarray | None = None,
                 margin: float = 1.05, where: str = "view", shift=(0.0, 0.0), remap=None):
    """Square crop around the projection of the hand-frame grid cube, resampled to size × size.

    image (H, W, 3) uint8, K (3, 3), cTh (4, 4). Returns (crop float32 (3, S, S) in [0, 1], K_crop,
    mask_crop int64 (S, S) or None). Pixels outside the image are black (mask: background).
    ``margin`` scales the crop about the cube's projection and ``shift`` moves its centre by that
    fraction of the crop's half-width (training augmentation; K_crop follows, so pixel-aligned
    features stay exact). ``remap`` maps the renderer's mask labels to the model's classes
    (default :func:`remap_mask`, 3 classes).
    """
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise InputError(f"{where}: image must be H×W×3 (RGB), got shape {img.shape}")
    H, W = img.shape[:2]
    corners = np.array([[sx, sy, sz] for sx in (-.5, .5) for sy in (-.5, .5) for sz in (-.5, .5)]) * side
    corners = corners + np.asarray(center)
    pc = corners @ cTh[:3, :3].T + cTh[:3, 3]
    if np.any(pc[:, 2] <= 1e-3):
        raise InputError(f"{where}: the hand-frame grid is (partly) behind the camera (check cTw and wTh)")
    uv = (pc @ np.asarray(K).T)
    uv = uv[:, :2] / uv[:, 2:3]
    lo, hi = uv.min(0), uv.max(0)
    half = 0.5 * float(max(hi - lo)) * margin
    cx, cy = 0.5 * (lo + hi) + half * np.asarray(shift, dtype=np.float64)
    x0, y0 = cx - half, cy - half
    s = size / (2 * half)  # crop pixels per image pixel
    S = np.array([[s, 0, -x0 * s], [0, s, -y0 * s], [0, 0, 1.0]])
    K_crop = S @ np.asarray(K, dtype=np.float64)
    # crop pixel centre (i + 0.5) → image continuous coordinate x0 + (i + 0.5) / s
    t = (np.arange(size) + 0.5) / s
    gx = (x0 + t) / W * 2 - 1
    gy = (y0 + t) / H * 2 - 1
    gy2, gx2 = np.meshgrid(gy, gx, indexing="ij")
    grid = torch.from_numpy(np.stack([gx2, gy2], -1)[None].astype(np.float32))
    src = torch.from_numpy(np.array(img[..., :3], dtype=np.uint8)).permute(2, 0, 1)[None].float() / 255.0
    crop = F.grid_sample(src, grid, mode="bilinear", padding_mode="zeros", align_corners=False)[0]
    mcrop = None
    if mask is not None:
        m = np.asarray(mask)
        if m.shape[:2] != (H, W):
            raise InputError(f"{where}: mask shape {m.shape[:2]} differs from image shape {(H, W)}")
        lab = torch.from_numpy((remap or remap_mask)(m).astype(np.float32))[None, None]
        mcrop = F.grid_sample(lab, grid, mode="nearest", padding_mode="zeros",
                              align_corners=False)[0, 0].round().long()
    return crop.numpy(), K_crop, (None if mcrop is None else mcrop.numpy())


def remap_mask(mask: np.ndarray, keep=(LABELS["hand"], LABELS["object"])) -> np.ndarray:
    """Renderer labels (``hoi_core.data.format.LABELS``: 0 bg, 1 hand, 2 object, 3 distractor,
    4 table) → 0 bg and the labels in ``keep`` (default hand and object; every other label → 0)."""
    m = np.asarray(mask)
    if m.ndim == 3:
        m = m[..., 0]
    out = np.zeros(m.shape, np.int64)
    for lab in keep:
        out[m == lab] = lab
    return out


# ------------------------------------------------------------------------------------------------
# the model

class SVHO(nn.Module):
    kind = KIND

    def __init__(self, cfg: SVHOConfig | dict | str, ae_hand: PVQVAE, ae_object: PVQVAE):
        super().__init__()
        if not isinstance(cfg, SVHOConfig):
            cfg = svho_config(cfg)
        n = ae_hand.cfg.n_patches
        if ae_object.cfg.n_patches != n:
            raise InputError(f"hand AE has {n}³ latent cells, object AE {ae_object.cfg.n_patches}³: they must match")
        cfg = dataclasses.replace(cfg, n_cells=n, K_hand=ae_hand.cfg.K, K_object=ae_object.cfg.K)
        self.cfg = cfg.validate()
        self.ae_hand = ae_hand.eval()
        self.ae_object = ae_object.eval()
        for p in list(ae_hand.parameters()) + list(ae_object.parameters()):
            p.requires_grad_(False)
        self.backbone = ResNet18(cfg.resnet_width)
        cin = sum(self.backbone.channels[l - 1] for l in cfg.feat_layers)
        self.reduce = nn.Linear(cin, cfg.feat_dim)
        q, hc = cfg.points_per_patch, cfg.head_channels
        layers: list[nn.Module] = [nn.Conv3d(cfg.feat_dim + 5, hc, 3, padding=1), nn.GroupNorm(8, hc), nn.ReLU()]
        if q > 1:
            layers += [nn.Conv3d(hc, hc, q, stride=q), nn.GroupNorm(8, hc), nn.ReLU()]
        for _ in range(cfg.head_layers):
            layers += [nn.Conv3d(hc, hc, 3, padding=1), nn.GroupNorm(8, hc), nn.ReLU()]
        self.head3d = nn.Sequential(*layers)
        self.out_hand = nn.Conv3d(hc, cfg.K_hand, 1)
        self.out_object = nn.Conv3d(hc, cfg.K_object, 1)
        c1, c2 = self.backbone.channels[0], self.backbone.channels[1]
        self.mask_head = nn.Sequential(nn.Conv2d(c1 + c2, 64, 3, padding=1), nn.ReLU(),
                                       nn.Conv2d(64, MASK_CLASSES, 1))
        self.register_buffer("points_h", cell_points_h(n, q, cfg.grid_center, cfg.grid_side), persistent=False)
        self.register_buffer("img_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("img_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def train(self, mode: bool = True):
        super().train(mode)
        self.ae_hand.eval()
        self.ae_object.eval()
        return self

    def load_heads_from(self, other: "SVHO") -> "SVHO":
        """Copy every trainable tensor (backbone, features, heads) of ``other`` (same config)."""
        sd = {k: v for k, v in other.state_dict().items() if not k.startswith(("ae_hand.", "ae_object."))}
        missing, unexpected = self.load_state_dict(sd, strict=False)
        bad = [k for k in missing if not k.startswith(("ae_hand.", "ae_object."))]
        if bad or unexpected:
            raise InputError(f"SVHO weights do not match: missing {bad[:3]}, unexpected {unexpected[:3]}")
        return self

    def trainable_parameters(self):
        return [p for n, p in self.named_parameters() if not n.startswith(("ae_hand.", "ae_object."))]

    def class_weights(self, K: int) -> torch.Tensor:
        w = torch.full((K,), float(self.cfg.other_weight))
        w[0] = float(self.cfg.empty_weight)
        return w

    def forward(self, image: torch.Tensor, K: torch.Tensor, cTh: torch.Tensor) -> dict:
        """image (B, 3, S, S) in [0, 1], K (B, 3, 3) of the crop, cTh (B, 4, 4) → logits and masks."""
        cfg = self.cfg
        B, _, Hh, Ww = image.shape
        if Hh != cfg.image_size or Ww != cfg.image_size:
            raise InputError(f"image crop {Hh}×{Ww}: this model expects {cfg.image_size}×{cfg.image_size}")
        x = (image - self.img_mean) / self.img_std
        feats = self.backbone(x, upto=max(cfg.feat_layers))
        uv, z = project(self.points_h, cTh.float(), K.float())
        g = torch.stack([uv[..., 0] / Ww * 2 - 1, uv[..., 1] / Hh * 2 - 1], -1)  # (B, P, 2)
        samp = [F.grid_sample(feats[l - 1], g[:, :, None], mode="bilinear", padding_mode="zeros",
                              align_corners=False)[..., 0] for l in cfg.feat_layers]  # (B, C, P)
        f = self.reduce(torch.cat(samp, 1).transpose(1, 2))  # (B, P, feat_dim)
        inside = ((g.abs() <= 1).all(-1) & (z > 0)).float()
        half = cfg.grid_side / 2
        pos = (self.points_h - self.points_h.new_tensor(cfg.grid_center)) / half
        zc = cTh[:, None, 2, 3].float()
        depth = (z - zc) / half
        geo = torch.cat([pos[None].expand(B, -1, -1), depth[..., None], inside[..., None]], -1)
        r = cfg.n_cells * cfg.points_per_patch
        vol = torch.cat([f, geo], -1).transpose(1, 2).reshape(B, -1, r, r, r)
        h = self.head3d(vol)
        # auxiliary mask: stride-4 map from stages 1 and 2
        m1 = feats[0]
        m2 = F.interpolate(feats[1], size=m1.shape[-2:], mode="bilinear", align_corners=False)
        mask_small = self.mask_head(torch.cat([m1, m2], 1))
        mask_logits = F.interpolate(mask_small, size=(Hh, Ww), mode="bilinear", align_corners=False)
        mprob = F.grid_sample(mask_small.softmax(1), g[:, :, None], mode="bilinear",
                              padding_mode="zeros", align_corners=False)[..., 0]  # (B, 3, P)
        mprob = mprob * inside[:, None]
        q = cfg.points_per_patch
        n = cfg.n_cells
        mcell = F.avg_pool3d(mprob.reshape(B, MASK_CLASSES, r, r, r), q) if q > 1 else \
            mprob.reshape(B, MASK_CLASSES, n, n, n)
        return {"hand": self.out_hand(h), "object": self.out_object(h), "mask_logits": mask_logits,
                "mask_cells": mcell}

    def loss(self, out: dict, z_hand: torch.Tensor, z_object: torch.Tensor, mask: torch.Tensor | None):
        l_h = F.cross_entropy(out["hand"], z_hand, weight=self.class_weights(self.cfg.K_hand).to(z_hand.device))
        l_o = F.cross_entropy(out["object"], z_object, weight=self.class_weights(self.cfg.K_object).to(z_hand.device))
        total = l_h + l_o
        logs = {"ce_hand": float(l_h.detach()), "ce_object": float(l_o.detach())}
        if mask is not None and self.cfg.mask_weight > 0:
            l_m = F.cross_entropy(out["mask_logits"], mask)
            total = total + self.cfg.mask_weight * l_m
            logs["ce_mask"] = float(l_m.detach())
        with torch.no_grad():
            logs["acc_hand"] = float((out["hand"].argmax(1) == z_hand).float().mean())
            logs["acc_object"] = float((out["object"].argmax(1) == z_object).float().mean())
        return total, logs

    # -- checkpoint ------------------------------------------------------------------------------
    def save(self, path, info: dict | None = None) -> None:
        from hoi_core.models.checkpoint import save_checkpoint
        info = dict(info or {})
        info["ae_hand"] = to_dict(self.ae_hand.cfg)
        info["ae_object"] = to_dict(self.ae_object.cfg)
        save_checkpoint(path, KIND, to_dict(self.cfg), dict(self.state_dict()), info)

    @classmethod
    def load(cls, path) -> tuple["SVHO", dict]:
        from hoi_core.models.checkpoint import load_checkpoint, split_prefix
        meta, tensors = load_checkpoint(path, kind=KIND)
        info = meta.get("info", {})
        if "ae_hand" not in info or "ae_object" not in info:
            raise InputError(f"checkpoint {path}: SVHO checkpoint without its autoencoder configs")
        ae_h = PVQVAE.from_tensors(info["ae_hand"], split_prefix(tensors, "ae_hand."), f"checkpoint {path} (ae_hand)")
        ae_o = PVQVAE.from_tensors(info["ae_object"], split_prefix(tensors, "ae_object."), f"checkpoint {path} (ae_object)")
        model = cls(svho_config(meta["config"]), ae_h, ae_o)
        try:
            model.load_state_dict(tensors, strict=True)
        except RuntimeError as e:
            raise InputError(f"checkpoint {path}: tensors do not match the SVHO config ({str(e).splitlines()[0]})") from None
        return model.eval(), meta


# ------------------------------------------------------------------------------------------------
# fusion over views

def fuse(probs: torch.Tensor, mode: str = "mean", mask_cells: torch.Tensor | None = None,
         eps: float = 0.05) -> torch.Tensor:
    """Fuse per-view probabilities (C, K, n, n, n) into (K, n, n, n).

    ``mean``: Eq. 3. ``confidence``: per-cell weights 1 − H/log K (+1e-3). ``mask``: per-cell weights
    ε + the view's predicted probability that the cell projects onto the part (``mask_cells`` (C, n, n, n)).
    Weights are normalised over the views of each cell.
    """
    if probs.ndim != 5:
        raise ValueError(f"probs must be (C, K, n, n, n), got {tuple(probs.shape)}")
    if mode == "mean":
        return probs.mean(0)
    if mode == "confidence":
        K = probs.shape[1]
        H = -(probs * probs.clamp_min(1e-12).log()).sum(1)
        w = (1.0 - H / math.log(K)).clamp_min(0) + 1e-3
    elif mode == "mask":
        if mask_cells is None:
            raise ValueError("mask fusion needs mask_cells")
        w = mask_cells + eps
    else:
        raise InputError(f"--fusion {mode!r}: choose one of {', '.join(FUSIONS)}")
    w = w / w.sum(0, keepdim=True)
    return (probs * w[:, None]).sum(0)
