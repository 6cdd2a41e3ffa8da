"""21-keypoint hand detector of the image-only reconstruction (docs/estimate.md).

Input: a square crop around the hand, located from the segmenter's hand mask (:func:`hand_box`; no
annotation is read at inference), resampled to ``crop_size``² by :func:`crop_images` (bilinear, exact
affine map: crop pixel i has its centre at image coordinate ``x0 + (i + 0.5) / s``).

Network: the project's ResNet-18 (stages 1–3) + an FPN decoder to stride 4 (32² heatmaps at 128²);
21 heatmap logits; **integral soft-argmax** (softmax over the map with a learned temperature, then the
expected pixel position, as in learnable triangulation's algebraic variant) gives sub-pixel joint
positions; a **per-joint confidence** logit reads the decoder features pooled under each joint's
heatmap plus the heatmap's peak mass. Joints follow the manopth 21-keypoint order.

Targets (trainer): crop-pixel joints from ``annotations.json`` ``joints2d``; visibility = the joint's
pixel is labelled hand in the rendered mask (so a joint hidden by the object or a distractor has a
low-confidence target). Checkpoint kind ``keypoints``.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from hoi_core.errors import InputError
from hoi_core.models.configs import KeypointConfig, keypoint_config, to_dict
from hoi_core.models.resnet import IMAGENET_MEAN, IMAGENET_STD, ResNet18

KIND = "keypoints"
STRIDE = 4
RECENTRE_ROUNDS = 1     # predictions re-cropped around their own joints (predict_recentred)
HAND_CANDIDATES = 3     # hand blobs tried per view; the keypoint confidence picks one (predict_located)


def _cbr(cin, cout):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, 1, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


# ------------------------------------------------------------------------------------------------
# crops (shared by training and inference)

def hand_box(hand_prob: np.ndarray, box_scale: float = 1.6, min_side: float = 24.0, thresh: float = 0.5,
             min_pixels: int = 12):
    """Square crop box (cx, cy, side) in image pixels around the largest hand blob, or None.

    ``hand_prob`` (H, W): the segmenter's hand probability (or a 0/1 mask). The box is the blob's
    bounding box (with the blobs close to it: a hand split by the object's handle), squared and scaled
    by ``box_scale`` about its centre (fingers hidden by the object lie outside the visible blob), at
    least ``min_side`` pixels.
    """
    boxes = hand_boxes(hand_prob, box_scale, min_side, thresh, min_pixels, max_candidates=1)
    return boxes[0] if boxes else None


def hand_boxes(hand_prob: np.ndarray, box_scale: float = 1.6, min_side: float = 24.0, thresh: float = 0.5,
               min_pixels: int = 12, max_candidates: int = HAND_CANDIDATES, min_ratio: float = 0.15) -> list:
    """Up to ``max_candidates`` crop boxes, one per hand blob (largest first; blobs of at least
    ``min_ratio`` × the largest one's pixels), each built as :func:`hand_box` builds its box: a skin-
    coloured distractor may be the largest "hand" blob, and the keypoint net's confidence picks among
    them (:meth:`KeypointNet.predict_located`)."""
    from scipy import ndimage

    m = np.asarray(hand_prob) >= thresh
    if m.sum() < min_pixels:
        return []
    lab, n = ndimage.label(m)
    sizes = ndimage.sum(m, lab, index=np.arange(1, n + 1)) if n > 1 else np.array([m.sum()], np.float64)
    sl = ndimage.find_objects(lab)
    order = np.argsort(-sizes, kind="stable")
    out = []
    for keep0 in order:
        if len(out) >= max_candidates or sizes[keep0] < max(min_pixels, min_ratio * sizes[order[0]]):
            break
        keep = int(keep0) + 1
        y0, y1 = sl[keep - 1][0].start, sl[keep - 1][0].stop
        x0, x1 = sl[keep - 1][1].start, sl[keep - 1][1].stop
        side0 = max(y1 - y0, x1 - x0)
        sel = np.zeros(n + 1, bool)
        sel[keep] = True
        for k in range(1, n + 1):
            if k == keep or sizes[k - 1] < min_pixels:
                continue
            ys, xs = sl[k - 1]
            gap = max(ys.start - y1, y0 - ys.stop, xs.start - x1, x0 - xs.stop, 0)
            if gap < 0.5 * side0:
                sel[k] = True
        mb = sel[lab]
        ys, xs = np.nonzero(mb)
        bx0, bx1, by0, by1 = xs.min(), xs.max() + 1, ys.min(), ys.max() + 1
        side = max(float(max(bx1 - bx0, by1 - by0)) * box_scale, float(min_side))
        box = (0.5 * (bx0 + bx1), 0.5 * (by0 + by1), side)
        if box not in out:
            out.append(box)
    return out


def joints_box(uv: np.ndarray, box_scale: float = 1.6, min_side: float = 24.0):
    """Square crop box (cx, cy, side) around 2D joints (21, 2): their bounding box, squared and scaled by
    ``box_scale`` about its centre, at least ``min_side`` pixels (the re-centred crop)."""
    uv = np.asarray(uv, np.float64)
    lo, hi = uv.min(0), uv.max(0)
    side = max(float((hi - lo).max()) * box_scale, float(min_side))
    return 0.5 * (lo[0] + hi[0]), 0.5 * (lo[1] + hi[1]), side


def crop_images(images: torch.Tensor, boxes: torch.Tensor, size: int) -> torch.Tensor:
    """Resample square boxes of a batch: images (B, C, H, W) float, boxes (B, 3) = (cx, cy, side) in
    pixels → (B, C, size, size) (bilinear; outside the image: 0)."""
    B, _, H, W = images.shape
    t = (torch.arange(size, dtype=images.dtype, device=images.device) + 0.5) / size - 0.5  # in box units
    cx, cy, side = boxes[:, 0:1], boxes[:, 1:2], boxes[:, 2:3]
    xs = cx + t[None] * side   # (B, size) image x of each crop column centre
    ys = cy + t[None] * side
    gx = (xs / W * 2 - 1)[:, None, :].expand(B, size, size)
    gy = (ys / H * 2 - 1)[:, :, None].expand(B, size, size)
    grid = torch.stack([gx, gy], -1)
    return F.grid_sample(images, grid, mode="bilinear", padding_mode="zeros", align_corners=False)


def to_crop(uv: torch.Tensor | np.ndarray, boxes, size: int):
    """Image pixels (B, J, 2) → crop pixels of ``crop_images`` boxes (B, 3)."""
    cx, cy, side = boxes[:, 0:1], boxes[:, 1:2], boxes[:, 2:3]
    s = size / side
    return (uv - (np.stack([cx, cy], -1) if isinstance(uv, np.ndarray) else torch.stack([cx, cy], -1))
            + side[..., None] / 2) * s[..., None]


def from_crop(uv, boxes, size: int):
    """Crop pixels (B, J, 2) → image pixels (inverse of :func:`to_crop`)."""
    cx, cy, side = boxes[:, 0:1], boxes[:, 1:2], boxes[:, 2:3]
    s = size / side
    c = np.stack([cx, cy], -1) if isinstance(uv, np.ndarray) else torch.stack([cx, cy], -1)
    return uv / s[..., None] - side[..., None] / 2 + c


# ------------------------------------------------------------------------------------------------
# the model

class KeypointNet(nn.Module):
    kind = KIND

    def __init__(self, cfg: KeypointConfig | dict | str = "cpu"):
        super().__init__()
        if not isinstance(cfg, KeypointConfig):
            cfg = keypoint_config(cfg)
        self.cfg = cfg.validate()
        self.backbone = ResNet18(cfg.width)
        ch = self.backbone.channels[:3]
        D = cfg.dec_channels
        self.lateral = nn.ModuleList([nn.Conv2d(c, D, 1) for c in ch])
        self.smooth = _cbr(D, D)
        self.heat = nn.Conv2d(D, cfg.n_joints, 1)
        self.log_beta = nn.Parameter(torch.tensor(0.0))       # soft-argmax temperature (learned)
        self.conf = nn.Linear(D + 1, 1)
        self.conf_bias = nn.Parameter(torch.zeros(cfg.n_joints))
        self.register_buffer("img_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("img_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, crop: torch.Tensor) -> dict:
        """crop (B, 3, S, S) in [0, 1] → ``uv`` (B, 21, 2) crop pixels, ``conf_logit`` (B, 21),
        ``heatmap`` (B, 21, S/4, S/4) normalised (sums to 1)."""
        S = self.cfg.crop_size
        if crop.ndim != 4 or crop.shape[1:] != (3, S, S):
            raise InputError(f"keypoints: crop batch must be (B, 3, {S}, {S}), got {tuple(crop.shape)}")
        x = (crop - self.img_mean) / self.img_std
        feats = self.backbone(x, upto=3)
        y = self.lateral[2](feats[2])
        for s in (1, 0):
            y = F.interpolate(y, size=feats[s].shape[-2:], mode="bilinear", align_corners=False) + self.lateral[s](feats[s])
        y = self.smooth(y)                                  # (B, D, S/4, S/4)
        B, D, h, w = y.shape
        logits = self.heat(y) * self.log_beta.exp()
        hm = logits.flatten(2).softmax(-1)                  # (B, J, h*w)
        cx = (torch.arange(w, dtype=y.dtype, device=y.device) + 0.5) * (S / w)
        cy = (torch.arange(h, dtype=y.dtype, device=y.device) + 0.5) * (S / h)
        hm2 = hm.view(B, -1, h, w)
        u = (hm2.sum(2) * cx).sum(-1)
        v = (hm2.sum(3) * cy).sum(-1)
        pooled = torch.einsum("bjp,bdp->bjd", hm, y.flatten(2))   # features under each heatmap
        peak = hm.max(-1).values[..., None] * (h * w) ** 0.5
        conf = self.conf(torch.cat([pooled, peak], -1))[..., 0] + self.conf_bias
        return {"uv": torch.stack([u, v], -1), "conf_logit": conf, "heatmap": hm2}

    @torch.no_grad()
    def predict(self, image: np.ndarray, box) -> tuple[np.ndarray, np.ndarray]:
        """One view: (H, W, 3) uint8 image and its hand box (cx, cy, side) → (uv (21, 2) image pixels,
        confidence (21,) in [0, 1])."""
        uv, conf = self.predict_many([image], [box])
        return uv[0], conf[0]

    @torch.no_grad()
    def predict_many(self, images: list[np.ndarray], boxes: list) -> tuple[np.ndarray, np.ndarray]:
        S = self.cfg.crop_size
        dev = next(self.parameters()).device
        crops = []
        for im, box in zip(images, boxes):
            t = torch.from_numpy(np.array(np.asarray(im)[..., :3], dtype=np.uint8)).permute(2, 0, 1).float()[None] / 255.0
            b = torch.tensor([box], dtype=torch.float32)
            crops.append(crop_images(t, b, S))
        out = self(torch.cat(crops).to(dev))
        b = np.asarray(boxes, dtype=np.float64)
        uv = from_crop(out["uv"].double().cpu().numpy(), b, S)
        return uv, torch.sigmoid(out["conf_logit"]).cpu().numpy()

    @torch.no_grad()
    def predict_recentred(self, images: list[np.ndarray], boxes: list, rounds: int = RECENTRE_ROUNDS):
        """:meth:`predict_many`, then ``rounds`` times again in a box re-centred on the predicted joints
        (their bounding box, squared and scaled by ``box_scale``, at least ``min_box_px``): a hand box
        from a poor mask (half the hand, or the hand and what it holds) gets the crop the network was
        trained on. Returns (uv, conf) of the last round."""
        uv, conf = self.predict_many(images, boxes)
        for _ in range(int(rounds)):
            boxes = [joints_box(u, self.cfg.box_scale, self.cfg.min_box_px) for u in uv]
            uv, conf = self.predict_many(images, boxes)
        return uv, conf

    @torch.no_grad()
    def predict_located(self, images: list[np.ndarray], candidates: list[list]):
        """Per image, :meth:`predict_recentred` in each candidate box (:func:`hand_boxes`) and the
        prediction of the most confident one (mean joint confidence). Images without a candidate get
        NaN joints and 0 confidence. Returns (uv (N, 21, 2), conf (N, 21), the chosen boxes)."""
        flat = [(i, b) for i, c in enumerate(candidates) for b in c]
        uv = np.full((len(images), self.cfg.n_joints, 2), np.nan)
        conf = np.zeros((len(images), self.cfg.n_joints))
        chosen = [None] * len(images)
        if not flat:
            return uv, conf, chosen
        u, c = self.predict_recentred([images[i] for i, _ in flat], [b for _, b in flat])
        best = np.full(len(images), -1.0)
        for k, (i, b) in enumerate(flat):
            score = float(c[k].mean())
            if score > best[i]:
                best[i], uv[i], conf[i], chosen[i] = score, u[k], c[k], b
        return uv, conf, chosen

    # -- checkpoint ------------------------------------------------------------------------------
    def save(self, path, info: dict | None = None) -> None:
        from hoi_core.models.checkpoint import save_checkpoint
        info = dict(info or {})
        info["signature"] = {"input": f"hand crop {self.cfg.crop_size}² (box from the segmenter's hand mask)",
                             "joints": "manopth-21"}
        save_checkpoint(path, KIND, to_dict(self.cfg), dict(self.state_dict()), info)

    @classmethod
    def load(cls, path) -> tuple["KeypointNet", dict]:
        from hoi_core.models.checkpoint import load_checkpoint
        meta, tensors = load_checkpoint(path, kind=KIND)
        model = cls(keypoint_config(meta["config"]))
        try:
            model.load_state_dict(tensors, strict=True)
        except RuntimeError as e:
            raise InputError(f"checkpoint {path}: tensors do not match the keypoint config "
                             f"({str(e).splitlines()[0]})") from None
        return model.eval(), meta
