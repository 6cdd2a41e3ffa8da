"""Full-image 5-class segmenter of the image-only reconstruction (docs/estimate.md).

Classes are the renderer's labels (:data:`hoi_core.data.format.LABELS`): 0 background, 1 hand, 2 held
object, 3 distractor, 4 table. Distractors stay their own class: the occlusion-aware hull treats them
as *unknown* space, never as free space, which a background label would wrongly carve.

Architecture (sized for 2 CPU cores, ``SegmenterConfig`` presets in :mod:`hoi_core.models.configs`):
the project's ResNet-18 (:mod:`hoi_core.models.resnet`) at ``width`` channels, stages 1–3 (strides 4, 8,
16); an FPN-style top-down decoder (1×1 laterals to ``dec_channels``, upsample-and-add); a shallow
stride-2 branch on the (2× downsampled) image for sharp edges; logits at stride 2, bilinearly upsampled to the
input. The input is the whole image resized to ``image_size``² (no annotation, no crop), so the same
network also *locates* the hand for the keypoint crop (:func:`hoi_core.models.keypoints.hand_box`).

Checkpoint kind ``segmenter``: safetensors + JSON config (:mod:`hoi_core.models.checkpoint`); the
metadata also names the input signature (``image_size``, classes), checked on load.
"""
from __future__ import annotations

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from hoi_core.errors import InputError
from hoi_core.models.configs import SegmenterConfig, segmenter_config, to_dict
from hoi_core.models.resnet import IMAGENET_MEAN, IMAGENET_STD, ResNet18

KIND = "segmenter"
CLASS_NAMES = ("background", "hand", "object", "distractor", "table")
N_CLASSES = len(CLASS_NAMES)


def _cbr(cin, cout, stride=1):
    return nn.Sequential(nn.Conv2d(cin, cout, 3, stride, 1, bias=False), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class Segmenter(nn.Module):
    kind = KIND

    def __init__(self, cfg: SegmenterConfig | dict | str = "cpu"):
        super().__init__()
        if not isinstance(cfg, SegmenterConfig):
            cfg = segmenter_config(cfg)
        self.cfg = cfg.validate()
        self.backbone = ResNet18(cfg.width)
        ch = self.backbone.channels[:3]
        D = cfg.dec_channels
        self.lateral = nn.ModuleList([nn.Conv2d(c, D, 1) for c in ch])
        self.smooth = _cbr(D, D)
        fc = cfg.fine_channels
        self.fine = _cbr(3, fc)   # applied at stride 2 (on the 2× downsampled image)
        self.squeeze = nn.Conv2d(D, fc, 1)
        self.head = nn.Sequential(_cbr(2 * fc, fc), nn.Conv2d(fc, N_CLASSES, 1))
        self.register_buffer("img_mean", torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("img_std", torch.tensor(IMAGENET_STD).view(1, 3, 1, 1), persistent=False)

    def forward(self, image: torch.Tensor) -> torch.Tensor:
        """image (B, 3, S, S) in [0, 1] → logits (B, 5, S, S)."""
        if image.ndim != 4 or image.shape[1] != 3:
            raise InputError(f"segmenter: image batch must be (B, 3, H, W), got {tuple(image.shape)}")
        H, W = image.shape[-2:]
        x = (image - self.img_mean) / self.img_std
        feats = self.backbone(x, upto=3)
        y = self.lateral[2](feats[2])
        for s in (1, 0):
            y = F.interpolate(y, size=feats[s].shape[-2:], mode="bilinear", align_corners=False) + self.lateral[s](feats[s])
        y = self.squeeze(self.smooth(y))
        fine = self.fine(F.avg_pool2d(x, 2))
        y = F.interpolate(y, size=fine.shape[-2:], mode="bilinear", align_corners=False)
        logits = self.head(torch.cat([y, fine], 1))
        return F.interpolate(logits, size=(H, W), mode="bilinear", align_corners=False)

    @torch.no_grad()
    def predict(self, images: list[np.ndarray], batch: int = 8) -> list[np.ndarray]:
        """Class probabilities (H, W, 5) float32 for each (H, W, 3) uint8 image, at its own size.

        Each image is resized to ``image_size``² (bilinear), segmented, and the logits resized back.
        """
        S = self.cfg.image_size
        dev = next(self.parameters()).device
        out = []
        for i in range(0, len(images), batch):
            chunk = images[i:i + batch]
            ts = []
            for im in chunk:
                a = np.asarray(im)
                if a.ndim != 3 or a.shape[2] < 3:
                    raise InputError(f"segmenter: images must be H×W×3, got shape {a.shape}")
                t = torch.from_numpy(np.array(a[..., :3], dtype=np.uint8)).permute(2, 0, 1).float()[None] / 255.0
                if t.shape[-2:] != (S, S):
                    t = F.interpolate(t, size=(S, S), mode="bilinear", align_corners=False, antialias=True)
                ts.append(t)
            logits = self(torch.cat(ts).to(dev))
            for im, lg in zip(chunk, logits):
                H, W = np.asarray(im).shape[:2]
                if (H, W) != (S, S):
                    lg = F.interpolate(lg[None], size=(H, W), mode="bilinear", align_corners=False)[0]
                out.append(lg.softmax(0).permute(1, 2, 0).cpu().numpy().astype(np.float32))
        return out

    # -- checkpoint ------------------------------------------------------------------------------
    def save(self, path, info: dict | None = None) -> None:
        from hoi_core.models.checkpoint import save_checkpoint
        info = dict(info or {})
        info["signature"] = {"input": f"rgb uint8 → resized {self.cfg.image_size}²", "classes": list(CLASS_NAMES)}
        save_checkpoint(path, KIND, to_dict(self.cfg), dict(self.state_dict()), info)

    @classmethod
    def load(cls, path) -> tuple["Segmenter", dict]:
        from hoi_core.models.checkpoint import load_checkpoint
        meta, tensors = load_checkpoint(path, kind=KIND)
        classes = meta.get("info", {}).get("signature", {}).get("classes")
        if classes is not None and list(classes) != list(CLASS_NAMES):
            raise InputError(f"checkpoint {path}: segmenter classes {classes}, this code expects {list(CLASS_NAMES)}")
        model = cls(segmenter_config(meta["config"]))
        try:
            model.load_state_dict(tensors, strict=True)
        except RuntimeError as e:
            raise InputError(f"checkpoint {path}: tensors do not match the segmenter config "
                             f"({str(e).splitlines()[0]})") from None
        return model.eval(), meta
