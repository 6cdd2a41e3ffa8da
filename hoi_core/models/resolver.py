"""The hull resolver: a small 3D UNet on the hand-frame grid, occlusion-aware hull → object TSDF.

Input (``CHANNELS``, all on the 64³ hand grid :func:`hoi_core.geometry.grid.hand_grid`, index
[i, j, k] = x, y, z, hand frame ``h``), built by :func:`features` from a
:class:`hoi_core.estimate.hull.Hull` and the (fitted) hand's TSDF:

    0 free      n_free / max(n_seen, 1)        share of the views that see the voxel and say free
    1 support   n_support / max(n_seen, 1)     ... that see the object there
    2 unknown   n_unknown / max(n_seen, 1)     ... where an occluder (hand behind, distractor) hides it
    3 seen      n_seen / n_views               share of all views with evidence
    4 occupied  the hull (0/1)
    5 hull_tsdf the hull's TSDF / trunc        in [-1, 1], negative inside
    6 hand_tsdf the hand's TSDF / trunc        in [-1, 1], negative inside (a fitted hand mesh at inference)

Output: the object TSDF / trunc (tanh), negative inside; :func:`resolve` returns it in metres, with
the surface at the iso-level ``cfg.level`` that the trainer calibrated on held-out samples (an L1 /
BCE-trained model hedges on ambiguous hull voxels toward "empty"; the calibrated level undoes that).
Fully convolutional (3 levels, GroupNorm, SiLU): it trains on 32³/48³ crops and runs on the whole
64³ grid. No flips anywhere: the hand frame is chiral.

:func:`carve` applies the hull's free space to any prior TSDF: ``sdf ← max(sdf_prior, sdf_allowed)``,
where the *allowed* region is everything the hull does not say is free (and not inside the hand) —
space the hull says is free can never be object.

Checkpoints: kind ``"resolver"`` (hoi_core/models/checkpoint.py), the config (with the channel list
and the hull parameters the training hulls used) in the metadata; another kind is refused by name.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from hoi_core.errors import InputError
from hoi_core.geometry.grid import HAND_GRID_CENTER, HAND_GRID_SIDE

KIND = "resolver"
CHANNELS = ("free", "support", "unknown", "seen", "occupied", "hull_tsdf", "hand_tsdf")


@dataclass
class ResolverConfig:
    channels: tuple = (16, 32, 64)   # width per UNet level (each level halves the resolution)
    groups: int = 4                  # GroupNorm groups
    in_channels: int = len(CHANNELS)
    inputs: tuple = CHANNELS         # the input signature, checked on load
    res: int = 64                    # grid the model runs on (hand_grid(res))
    trunc: float = 0.02              # TSDF truncation (m): output × trunc = metres
    crop: int = 32                   # training crop side (voxels); a multiple of 2**(levels-1)
    surface_weight: float = 4.0      # extra L1 weight where |target| < 0.5 trunc
    bce_weight: float = 0.5          # weight of the occupancy-sign BCE
    bce_scale: float = 3.0           # occupancy logit = -bce_scale * pre-tanh output
    residual: float = 2.0            # pre-tanh output = residual * hull_tsdf channel + UNet (0: off);
                                     # the head starts at zero, so an untrained model returns the hull
    level: float = 0.0               # iso-level of the tanh output taken as the surface (calibrated
                                     # on the validation samples by the trainer: the best mean IoU)
    grid_center: tuple = HAND_GRID_CENTER
    grid_side: float = HAND_GRID_SIDE
    hull_params: dict = field(default_factory=dict)   # HullParams of the training hulls (for the record)

    def validate(self) -> "ResolverConfig":
        if len(self.channels) < 2 or min(self.channels) < 2:
            raise InputError(f"resolver config: channels needs >= 2 levels of >= 2, got {self.channels}")
        if any(c % self.groups for c in self.channels):
            raise InputError(f"resolver config: every width in {self.channels} must be a multiple of "
                             f"groups {self.groups}")
        f = 2 ** (len(self.channels) - 1)
        if self.res % f or self.crop % f:
            raise InputError(f"resolver config: res {self.res} and crop {self.crop} must be multiples of {f}")
        if tuple(self.inputs) != CHANNELS or self.in_channels != len(CHANNELS):
            raise InputError(f"resolver config: inputs {tuple(self.inputs)} do not match this code's {CHANNELS}")
        return self


PRESETS = {
    "cpu": ResolverConfig(),
    "tiny": ResolverConfig(channels=(4, 8, 16), groups=2, crop=16),
}


def resolver_config(preset_or_dict="cpu", overrides: dict | None = None) -> ResolverConfig:
    """A config from a preset name or a dict (a checkpoint's), plus field overrides."""
    if isinstance(preset_or_dict, ResolverConfig):
        cfg = dataclasses.replace(preset_or_dict)
    elif isinstance(preset_or_dict, str):
        if preset_or_dict not in PRESETS:
            raise InputError(f"unknown resolver preset {preset_or_dict!r} (choose {sorted(PRESETS)})")
        cfg = dataclasses.replace(PRESETS[preset_or_dict])
    elif isinstance(preset_or_dict, dict):
        known = {f.name for f in dataclasses.fields(ResolverConfig)}
        bad = sorted(set(preset_or_dict) - known)
        if bad:
            raise InputError(f"resolver config: unknown fields {bad}")
        # checkpoints written before the residual option existed were trained without it
        cfg = ResolverConfig(**{"residual": 0.0, **preset_or_dict})
    else:
        raise InputError(f"resolver config must be a preset name or a dict, got {type(preset_or_dict).__name__}")
    from hoi_core.models.configs import check_overrides
    check_overrides({k: v for k, v in (overrides or {}).items() if k != "hull_params"}, ResolverConfig)
    for k, v in (overrides or {}).items():
        if not hasattr(cfg, k):
            raise InputError(f"--set {k}: not a resolver config field")
        setattr(cfg, k, v)
    for k in ("channels", "inputs", "grid_center"):
        setattr(cfg, k, tuple(getattr(cfg, k)))
    return cfg.validate()


def config_dict(cfg: ResolverConfig) -> dict:
    d = dataclasses.asdict(cfg)
    for k in ("channels", "inputs", "grid_center"):
        d[k] = list(d[k])
    return d


# ----------------------------------------------------------------------------------------------
# the network
# ----------------------------------------------------------------------------------------------
class _Block(nn.Module):
    """Two 3×3×3 convs with GroupNorm + SiLU."""

    def __init__(self, cin: int, cout: int, groups: int):
        super().__init__()
        self.net = nn.Sequential(
            nn.Conv3d(cin, cout, 3, padding=1, bias=False), nn.GroupNorm(groups, cout), nn.SiLU(),
            nn.Conv3d(cout, cout, 3, padding=1, bias=False), nn.GroupNorm(groups, cout), nn.SiLU())

    def forward(self, x):
        return self.net(x)


class Resolver(nn.Module):
    """3D UNet: (B, 7, D, D, D) features → (B, D, D, D) pre-tanh output (D a multiple of 2^(L-1)).

    With ``cfg.residual`` = r > 0 the output is r · (hull TSDF / trunc) plus the UNet's correction,
    whose last layer starts at zero: training starts from the hull and learns what to change."""

    kind = KIND

    def __init__(self, cfg: ResolverConfig | str | dict = "cpu"):
        super().__init__()
        cfg = resolver_config(cfg) if not isinstance(cfg, ResolverConfig) else cfg.validate()
        self.cfg = cfg
        ch, g = list(cfg.channels), cfg.groups
        self.enc = nn.ModuleList()
        cin = cfg.in_channels
        for c in ch:
            self.enc.append(_Block(cin, c, g))
            cin = c
        self.pool = nn.AvgPool3d(2)
        self.up = nn.ModuleList()
        self.dec = nn.ModuleList()
        for lo, hi in zip(reversed(ch[:-1]), reversed(ch[1:])):
            self.up.append(nn.ConvTranspose3d(hi, lo, 2, stride=2))
            self.dec.append(_Block(2 * lo, lo, g))
        self.head = nn.Conv3d(ch[0], 1, 1)
        if cfg.residual:
            nn.init.zeros_(self.head.weight)
            nn.init.zeros_(self.head.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.ndim != 5 or x.shape[1] != self.cfg.in_channels:
            raise InputError(f"resolver input must be (B, {self.cfg.in_channels}, D, D, D), got {tuple(x.shape)}")
        f = 2 ** (len(self.enc) - 1)
        if any(s % f for s in x.shape[2:]):
            raise InputError(f"resolver input sides {tuple(x.shape[2:])} must be multiples of {f}")
        base = x[:, CHANNELS.index("hull_tsdf")] * self.cfg.residual if self.cfg.residual else None
        skips = []
        for i, blk in enumerate(self.enc):
            x = blk(x if i == 0 else self.pool(x))
            skips.append(x)
        for up, blk, skip in zip(self.up, self.dec, reversed(skips[:-1])):
            x = blk(torch.cat([up(x), skip], dim=1))
        out = self.head(x)[:, 0]
        return out if base is None else out + base

    def n_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())

    # -- checkpoint ----------------------------------------------------------------------------
    def save(self, path, info: dict | None = None) -> None:
        from hoi_core.models.checkpoint import save_checkpoint

        save_checkpoint(path, KIND, config_dict(self.cfg), dict(self.state_dict()), info or {})

    @classmethod
    def from_tensors(cls, config: dict, tensors: dict, where: str = "checkpoint") -> "Resolver":
        model = cls(resolver_config(config))
        try:
            model.load_state_dict(tensors, strict=True)
        except RuntimeError as e:
            raise InputError(f"{where}: tensors do not match the resolver config ({str(e).splitlines()[0]})") from None
        return model.eval()

    @classmethod
    def load(cls, path) -> tuple["Resolver", dict]:
        from hoi_core.models.checkpoint import load_checkpoint

        meta, tensors = load_checkpoint(path, kind=KIND)
        return cls.from_tensors(meta["config"], tensors, where=f"checkpoint {path}"), meta


def loss_terms(cfg: ResolverConfig, out: torch.Tensor, target: torch.Tensor) -> dict:
    """Losses of the pre-tanh output ``out`` against the target TSDF / trunc (both (B, D, D, D)):
    surface-weighted L1 on tanh(out) vs the clamped target, plus BCE on the occupancy sign."""
    t = target.clamp(-1, 1)
    pred = torch.tanh(out)
    w = 1.0 + cfg.surface_weight * (t.abs() < 0.5).to(out.dtype)
    l1 = (w * (pred - t).abs()).sum() / w.sum()
    occ = (t < 0).to(out.dtype)
    bce = nn.functional.binary_cross_entropy_with_logits(-cfg.bce_scale * out, occ)
    return {"loss": l1 + cfg.bce_weight * bce, "l1": l1.detach(), "bce": bce.detach()}


# ----------------------------------------------------------------------------------------------
# features, inference, carving
# ----------------------------------------------------------------------------------------------
def _check_grid(hull, cfg: ResolverConfig):
    g = hull.grid
    if g.res != cfg.res or not np.allclose(g.center, cfg.grid_center) or not np.isclose(g.side, cfg.grid_side):
        raise InputError(f"hull grid (res {g.res}, centre {g.center}, side {g.side}) does not match the "
                         f"resolver's (res {cfg.res}, centre {cfg.grid_center}, side {cfg.grid_side}); "
                         f"build the hull on hand_grid({cfg.res})")


def features(hull, hand_tsdf, trunc: float = 0.02) -> np.ndarray:
    """(7, R, R, R) float32 input channels (``CHANNELS``) from a Hull and the hand's TSDF (metres,
    negative inside, on the hull's grid)."""
    h = np.asarray(hand_tsdf, dtype=np.float32)
    if h.shape != hull.grid.shape:
        raise InputError(f"hand_tsdf has shape {h.shape}, expected the hull grid's {hull.grid.shape}")
    if not np.all(np.isfinite(h)):
        raise InputError("hand_tsdf contains NaN or inf")
    fr = hull.fractions()
    return np.stack([fr["free"], fr["support"], fr["unknown"], fr["seen"], hull.occupied.astype(np.float32),
                     hull.tsdf(trunc) / trunc, np.clip(h / trunc, -1, 1)]).astype(np.float32)


@torch.no_grad()
def predict(model: Resolver, x: np.ndarray, tile: int | None = None, batch: int = 8, device=None) -> np.ndarray:
    """tanh output (R,R,R) float32 of the model on features ``x`` (7,R,R,R).

    ``tile=None``: one pass over the whole grid. ``tile=T``: overlapping T³ tiles (stride T/2, the
    training crop size by default when ``tile=0``), blended with tent weights — the GroupNorm statistics
    then come from blocks of the size the model was trained on."""
    cfg = model.cfg
    p = next(model.parameters())
    dev = device or p.device
    was = model.training
    model.eval()
    try:
        R = x.shape[-1]
        T = cfg.crop if tile == 0 else tile
        if T is None or T >= R:
            xt = torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))[None].to(dev, p.dtype)
            return torch.tanh(model(xt))[0].float().cpu().numpy()
        f = 2 ** (len(cfg.channels) - 1)
        if T % f or T < f:
            raise InputError(f"tile {T} must be a positive multiple of {f}")
        stride = max(f, T // 2)
        starts = list(range(0, R - T + 1, stride))
        if starts[-1] != R - T:
            starts.append(R - T)
        ramp = 1.0 - np.abs(np.arange(T) + 0.5 - T / 2) / (T / 2) + 1e-3
        w = (ramp[:, None, None] * ramp[None, :, None] * ramp[None, None, :]).astype(np.float32)
        acc = np.zeros((R, R, R), np.float32)
        wsum = np.zeros((R, R, R), np.float32)
        corners = [(a, b, c) for a in starts for b in starts for c in starts]
        for s in range(0, len(corners), batch):
            cs = corners[s:s + batch]
            xb = np.stack([x[:, a:a + T, b:b + T, c:c + T] for a, b, c in cs]).astype(np.float32)
            out = torch.tanh(model(torch.from_numpy(xb).to(dev, p.dtype))).float().cpu().numpy()
            for (a, b, c), o in zip(cs, out):
                acc[a:a + T, b:b + T, c:c + T] += o * w
                wsum[a:a + T, b:b + T, c:c + T] += w
        return acc / wsum
    finally:
        model.train(was)


def resolve(model: Resolver, hull, hand_tsdf, tile: int | None = None, device=None) -> np.ndarray:
    """Object TSDF (R, R, R) float32 in metres (negative inside, ±trunc) on the hull's grid.

    ``hull``: an :class:`~hoi_core.estimate.hull.Hull` on ``hand_grid(model.cfg.res)``;
    ``hand_tsdf``: the (fitted) hand's TSDF on the same grid, metres (hoi_core.geometry.sdf.mesh_to_tsdf
    of the hand mesh in the hand frame); ``tile``: see :func:`predict`. The raw resolver output;
    :func:`carve` it with the hull.
    """
    cfg = model.cfg
    _check_grid(hull, cfg)
    out = predict(model, features(hull, hand_tsdf, cfg.trunc), tile=tile, device=device)
    return (np.clip(out - cfg.level, -1.0, 1.0) * cfg.trunc).astype(np.float32)


def calibrate_level(preds, targets, levels=None) -> tuple[float, dict]:
    """The iso-level of tanh outputs ``preds`` (list of (R,R,R)) with the best mean occupancy IoU
    against ``targets`` (TSDF / trunc, negative inside); returns (level, {level: mean IoU})."""
    levels = np.round(np.linspace(-0.6, 0.6, 13), 3) if levels is None else levels
    ious = {}
    for L in levels:
        v = []
        for p, t in zip(preds, targets):
            a, g = p < L, np.asarray(t) < 0
            u = (a | g).sum()
            v.append((a & g).sum() / u if u else 1.0)
        ious[float(L)] = float(np.mean(v))
    best = max(ious, key=lambda k: (ious[k], -abs(k)))
    return best, ious


def free_space(hull) -> np.ndarray:
    """(R,R,R) bool: voxels the hull says are empty — at least one view says free and the summed
    evidence is below the hull's threshold — plus the hand's interior when the hull had one."""
    free = (hull.n_free >= 1) & (hull.logodds < hull.params.tau)
    hi = getattr(hull, "hand_inside", None)
    if hi is not None:
        free |= hi
    return free


def carve(prior_tsdf, hull, mode: str = "free", trunc: float | None = None) -> np.ndarray:
    """``sdf ← max(sdf_prior, sdf_allowed)`` (metres, float32, same grid as the hull).

    ``mode="free"`` (default): the allowed region is everything but :func:`free_space` — space the
    hull says is free can never be object, space no view could check (behind the hand in every
    view) stays the prior's. ``mode="hull"``: the allowed region is the hull itself (``occupied``).
    Carving never adds occupied voxels: the result is inside both the prior and the allowed region.
    """
    from hoi_core.estimate.hull import occupancy_tsdf

    s = np.asarray(prior_tsdf, dtype=np.float32)
    if s.shape != hull.grid.shape:
        raise InputError(f"prior TSDF has shape {s.shape}, expected the hull grid's {hull.grid.shape}")
    if mode == "free":
        allowed = ~free_space(hull)
    elif mode == "hull":
        allowed = hull.occupied
    else:
        raise InputError(f"carve mode must be 'free' or 'hull', got {mode!r}")
    t = float(np.nanmax(np.abs(s))) if trunc is None else float(trunc)
    t = max(t, hull.grid.voxel)
    return np.maximum(s, occupancy_tsdf(allowed, hull.grid, t)).astype(np.float32)
