"""Model configurations, kept apart from the model code (AutoSDF style).

Two presets per model:

- ``paper``: the SVHO paper's stated sizes (128³ TSDF, 8³ patches of 16³, K = 512, V = 128, ResNet-18
  at full width). Values the paper leaves out (encoder widths, mixing depth, MLP width, β, image size)
  follow AutoSDF / VQ-VAE defaults and are marked "not stated" in docs/svho.md.
- ``cpu`` (the default): sized by measurement on 2 CPU cores (see docs/svho.md, "Choosing the CPU
  configuration"): 64³ TSDF, 8³ patches of 8³, a lean encoder of non-overlapping stride-2 convolutions,
  K = 512, V = 64, 4096 query points per sample; SVHO at 128² crops with a half-width ResNet-18.

Configs are plain dataclasses that round-trip through JSON (stored inside every checkpoint).
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from hoi_core.errors import InputError
from hoi_core.geometry.grid import HAND_GRID_CENTER, HAND_GRID_SIDE


@dataclass
class PVQVAEConfig:
    res: int = 64                    # TSDF resolution (R³)
    patch: int = 8                   # patch side in voxels; R / patch patches per axis
    K: int = 512                     # codebook entries
    V: int = 64                      # code length
    enc_channels: tuple = (16, 32, 64)  # one stride-2 stage per entry (log2(patch) stages)
    enc_kernel: int = 2              # 2 = non-overlapping stride-2 convs (lean); 4 = AutoSDF-like (pad 1)
    mix_layers: int = 2              # 3×3×3 convs mixing codes across neighbouring patches
    mlp_width: int = 128
    mlp_layers: int = 5              # the paper's 5-layer MLP decoder D(e, p)
    pos_freqs: int = 4               # Fourier features of p (0 = raw xyz only)
    beta: float = 0.25               # commitment weight (VQ-VAE default; not stated in the paper)
    trunc: float = 0.02              # TSDF truncation in metres (project default)
    restart_interval: int = 25       # dead-code restart check every N batches, doubling after a restart
    n_query: int = 4096              # query points per sample for the L1 loss
    near_frac: float = 0.5           # fraction of query points drawn from |s| < trunc voxels
    grid_center: tuple = HAND_GRID_CENTER
    grid_side: float = HAND_GRID_SIDE

    @property
    def n_patches(self) -> int:
        return self.res // self.patch

    def validate(self) -> "PVQVAEConfig":
        if self.res % self.patch:
            raise InputError(f"pvqvae config: res {self.res} is not a multiple of patch {self.patch}")
        p = self.patch
        stages = p.bit_length() - 1
        if 2 ** stages != p:
            raise InputError(f"pvqvae config: patch {p} must be a power of two")
        if len(self.enc_channels) != stages:
            raise InputError(
                f"pvqvae config: enc_channels needs {stages} entries for patch {p}, got {len(self.enc_channels)}")
        if self.enc_kernel not in (2, 4):
            raise InputError("pvqvae config: enc_kernel must be 2 or 4")
        if self.mlp_layers < 2:
            raise InputError("pvqvae config: mlp_layers must be >= 2")
        return self


@dataclass
class SVHOConfig:
    image_size: int = 128            # square crop around the projected hand-frame grid
    resnet_width: int = 32           # ResNet-18 base width (64 = torchvision layout, loads its weights)
    feat_layers: tuple = (1, 2, 3)   # ResNet stages sampled for pixel-aligned features
    feat_dim: int = 64               # per-point feature channels after the 1×1 reduction
    points_per_patch: int = 2        # sub-points per patch axis (2 → a 16³ point grid pooled to 8³)
    head_channels: int = 96
    head_layers: int = 3             # 3×3×3 convs at the latent resolution
    n_cells: int = 8                 # latent cube side (AE res / patch)
    K_hand: int = 512
    K_object: int = 512
    empty_weight: float = 0.25       # CE weight of the empty-space index (index 0 after canonicalisation)
    other_weight: float = 0.75       # CE weight of each other index
    mask_weight: float = 0.5         # weight of the auxiliary hand-object mask loss
    grid_center: tuple = HAND_GRID_CENTER
    grid_side: float = HAND_GRID_SIDE

    def validate(self) -> "SVHOConfig":
        if self.image_size % 32:
            raise InputError(f"svho config: image_size {self.image_size} must be a multiple of 32")
        if not set(self.feat_layers) <= {1, 2, 3, 4} or not self.feat_layers:
            raise InputError("svho config: feat_layers must be a non-empty subset of 1..4")
        return self


@dataclass
class SegmenterConfig:
    image_size: int = 256            # the whole image is resized to image_size² (no crop, no annotation)
    width: int = 16                  # ResNet-18 base width (stages 1-3 used)
    dec_channels: int = 32           # FPN decoder channels
    fine_channels: int = 16          # stride-2 image branch for sharp edges

    def validate(self) -> "SegmenterConfig":
        if self.image_size % 16 or self.image_size < 32:
            raise InputError(f"segmenter config: image_size {self.image_size} must be a multiple of 16, >= 32")
        if min(self.width, self.dec_channels, self.fine_channels) < 4:
            raise InputError("segmenter config: channel counts must be >= 4")
        return self


@dataclass
class KeypointConfig:
    crop_size: int = 128             # square hand crop (located from the segmenter's hand mask)
    width: int = 16                  # ResNet-18 base width (stages 1-3 used)
    dec_channels: int = 32
    n_joints: int = 21               # manopth keypoint order
    box_scale: float = 1.6           # crop side = box_scale × the hand-mask box's longer side
    min_box_px: float = 24.0         # smallest crop side in image pixels
    heatmap_sigma: float = 1.0       # target Gaussian σ in heatmap cells (stride 4)

    def validate(self) -> "KeypointConfig":
        if self.crop_size % 16 or self.crop_size < 32:
            raise InputError(f"keypoint config: crop_size {self.crop_size} must be a multiple of 16, >= 32")
        if self.n_joints != 21:
            raise InputError("keypoint config: n_joints must be 21 (manopth order)")
        if not self.box_scale > 1.0:
            raise InputError("keypoint config: box_scale must be > 1")
        return self


@dataclass
class IHOIConfig:
    """iHOI (thesis ch. 4): pixel-aligned image features + articulation embedding → object SDF."""
    image_size: int = 128            # square crop around the projected hand-frame grid (as SVHO)
    resnet_width: int = 16           # ResNet-18 base width (64 = torchvision layout, loads its weights)
    feat_layers: tuple = (1, 2, 3)   # stages sampled at the query's pixel
    feat_dim: int = 64               # pixel feature after the linear reduction; the global feature is added
    pe_freqs: int = 6                # sinusoidal frequencies of the point's position (iHOI: 10)
    embed: str = "joints"            # joints (48-D joint-frame coords) | theta (raw 45-D pose) | none
    hidden: int = 128                # decoder MLP width (iHOI: 512)
    layers: int = 5                  # decoder linear layers before the output (iHOI: 8)
    skip: int = 2                    # the decoder input is concatenated again before this layer (iHOI: 4)
    trunc: float = 0.02              # SDF clamp in metres (iHOI's released loss: ±0.1 of 0.2 m)
    mask_weight: float = 0.5         # auxiliary 4-class mask (bg, hand, object, distractor) CE weight
    n_points: int = 1024             # SDF samples per training sample and step
    train_views: int = 3             # up to this many views fused per training sample (half the samples: 1)
    vis_eps: float = 0.05            # view weight floor in the fusion (visibility = 1 − p(distractor))
    grid_center: tuple = HAND_GRID_CENTER
    grid_side: float = HAND_GRID_SIDE

    def validate(self) -> "IHOIConfig":
        if self.image_size % 32:
            raise InputError(f"ihoi config: image_size {self.image_size} must be a multiple of 32")
        if not set(self.feat_layers) <= {1, 2, 3, 4} or not self.feat_layers:
            raise InputError("ihoi config: feat_layers must be a non-empty subset of 1..4")
        if self.embed not in ("joints", "theta", "none"):
            raise InputError(f"ihoi config: embed {self.embed!r}: choose joints, theta or none")
        if self.layers < 2 or not 0 < self.skip < self.layers:
            raise InputError(f"ihoi config: need layers >= 2 and 0 < skip < layers (got {self.layers}, {self.skip})")
        if min(self.resnet_width, self.feat_dim, self.hidden, self.n_points, self.train_views) < 1:
            raise InputError("ihoi config: widths, n_points and train_views must be >= 1")
        if not self.trunc > 0:
            raise InputError("ihoi config: trunc must be > 0")
        return self


SEGMENTER_PRESETS = {
    "cpu": SegmenterConfig(),
    "paper": SegmenterConfig(image_size=512, width=64, dec_channels=128, fine_channels=32),
    "tiny": SegmenterConfig(image_size=64, width=8, dec_channels=16, fine_channels=8),
}
KEYPOINT_PRESETS = {
    "cpu": KeypointConfig(),
    "paper": KeypointConfig(crop_size=256, width=64, dec_channels=128),
    "tiny": KeypointConfig(crop_size=64, width=8, dec_channels=16),
}


def _preset(presets, cls, what, preset_or_dict, overrides):
    if isinstance(preset_or_dict, str):
        if preset_or_dict not in presets:
            raise InputError(f"unknown {what} preset {preset_or_dict!r} (choose {sorted(presets)})")
        cfg = dataclasses.replace(presets[preset_or_dict])
    else:
        cfg = cls(**_to_tuple(dict(preset_or_dict), cls))
    if overrides:
        check_overrides(overrides, cls)
        cfg = dataclasses.replace(cfg, **_to_tuple(overrides, cls))
    return cfg.validate()


def segmenter_config(preset_or_dict="cpu", **overrides) -> SegmenterConfig:
    return _preset(SEGMENTER_PRESETS, SegmenterConfig, "segmenter", preset_or_dict, overrides)


def keypoint_config(preset_or_dict="cpu", **overrides) -> KeypointConfig:
    return _preset(KEYPOINT_PRESETS, KeypointConfig, "keypoint", preset_or_dict, overrides)


PVQVAE_PRESETS = {
    "cpu": PVQVAEConfig(),
    "paper": PVQVAEConfig(res=128, patch=16, K=512, V=128, enc_channels=(32, 64, 128, 128),
                          enc_kernel=4, mix_layers=2, mlp_width=128, n_query=16384),
    # For tests and smoke runs only.
    "tiny": PVQVAEConfig(res=32, patch=4, K=32, V=16, enc_channels=(16, 32), mix_layers=1,
                         mlp_width=64, n_query=2048),
}

SVHO_PRESETS = {
    "cpu": SVHOConfig(),
    "paper": SVHOConfig(image_size=224, resnet_width=64, feat_dim=128, head_channels=256),
    "tiny": SVHOConfig(image_size=64, resnet_width=16, feat_dim=32, head_channels=32, head_layers=1),
}


IHOI_PRESETS = {
    "cpu": IHOIConfig(),
    # the thesis / released code's sizes (ResNet-34 there; the project's ResNet-18 at full width here)
    "paper": IHOIConfig(image_size=224, resnet_width=64, feat_dim=256, pe_freqs=10, hidden=512, layers=8,
                        skip=4, n_points=4096),
    "tiny": IHOIConfig(image_size=64, resnet_width=8, feat_dim=16, pe_freqs=2, hidden=32, layers=3, skip=1,
                       n_points=256, train_views=2),
}


def ihoi_config(preset_or_dict="cpu", **overrides) -> IHOIConfig:
    return _preset(IHOI_PRESETS, IHOIConfig, "ihoi", preset_or_dict, overrides)


def _kind(value, annotation: str) -> str | None:
    """The kind of a config field's value ('an integer', ...), or None for a kind not checked here."""
    if annotation == "bool" or isinstance(value, bool):
        return "true or false"
    if annotation == "int":
        return "an integer"
    if annotation == "float":
        return "a finite number"
    if annotation == "str":
        return "a string"
    return None


def _fits(v, kind: str) -> bool:
    import math
    if kind == "true or false":
        return isinstance(v, bool)
    if kind == "an integer":
        return isinstance(v, int) and not isinstance(v, bool)
    if kind == "a finite number":
        return isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
    if kind == "a string":
        return isinstance(v, str)
    return True


def check_overrides(overrides: dict, cls) -> None:
    """``--set KEY=VALUE`` values must have the field's type (``--set K=abc`` used to reach torch as a string):
    an :class:`InputError` names the key, the value and the type expected."""
    fields = {f.name: f for f in dataclasses.fields(cls)}
    for k, v in (overrides or {}).items():
        f = fields.get(k)
        if f is None:
            raise InputError(f"--set {k}: not a {cls.__name__} field (known: {', '.join(sorted(fields))})")
        ann = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", "")
        default = f.default if f.default is not dataclasses.MISSING else None
        if ann == "tuple":
            items = list(default) if isinstance(default, (tuple, list)) else []
            kind = _kind(items[0], type(items[0]).__name__) if items else None
            if not isinstance(v, (list, tuple)) or (kind and not all(_fits(x, kind) for x in v)):
                plural = {"an integer": "integers", "a finite number": "finite numbers", "a string": "strings",
                          "true or false": "booleans"}.get(kind, "values")
                raise InputError(f"--set {k}={_show(v)}: {cls.__name__}.{k} expects a JSON list of {plural} "
                                 f"(e.g. --set {k}={_show(items)})")
            continue
        kind = _kind(default, ann)
        if kind and not _fits(v, kind):
            raise InputError(f"--set {k}={_show(v)}: {cls.__name__}.{k} expects {kind} "
                             f"(e.g. --set {k}={default!r})")


def _show(v) -> str:
    import json
    try:
        return json.dumps(v) if not isinstance(v, str) else v
    except (TypeError, ValueError):
        return repr(v)


def _to_tuple(d: dict, cls) -> dict:
    out = {}
    names = {f.name: f for f in dataclasses.fields(cls)}
    for k, v in d.items():
        if k not in names:
            raise InputError(f"{cls.__name__}: unknown config key {k!r}")
        out[k] = tuple(v) if isinstance(v, list) else v
    return out


def pvqvae_config(preset_or_dict="cpu", **overrides) -> PVQVAEConfig:
    """A PVQVAEConfig from a preset name or a dict (e.g. a checkpoint's JSON), plus overrides."""
    if isinstance(preset_or_dict, str):
        if preset_or_dict not in PVQVAE_PRESETS:
            raise InputError(f"unknown P-VQ-VAE preset {preset_or_dict!r} (choose {sorted(PVQVAE_PRESETS)})")
        cfg = dataclasses.replace(PVQVAE_PRESETS[preset_or_dict])
    else:
        cfg = PVQVAEConfig(**_to_tuple(dict(preset_or_dict), PVQVAEConfig))
    if overrides:
        check_overrides(overrides, PVQVAEConfig)
        cfg = dataclasses.replace(cfg, **_to_tuple(overrides, PVQVAEConfig))
    return cfg.validate()


def svho_config(preset_or_dict="cpu", **overrides) -> SVHOConfig:
    if isinstance(preset_or_dict, str):
        if preset_or_dict not in SVHO_PRESETS:
            raise InputError(f"unknown SVHO preset {preset_or_dict!r} (choose {sorted(SVHO_PRESETS)})")
        cfg = dataclasses.replace(SVHO_PRESETS[preset_or_dict])
    else:
        cfg = SVHOConfig(**_to_tuple(dict(preset_or_dict), SVHOConfig))
    if overrides:
        check_overrides(overrides, SVHOConfig)
        cfg = dataclasses.replace(cfg, **_to_tuple(overrides, SVHOConfig))
    return cfg.validate()


def to_dict(cfg) -> dict:
    d = dataclasses.asdict(cfg)
    return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}
