"""G-HOP at CPU scale (thesis ch. 7; docs/ghop.md): a diffusion prior over hand-object *interaction grids*.

**The interaction grid** (:class:`InteractionGrid`) lives in the hand frame ``h`` on the project's hand grid
(:func:`hoi_core.geometry.grid.hand_grid`, 0.32 m, centre (0.06, 0, −0.03)) at the latent resolution
``latent_res`` (16³, 2 cm cells). It has ``z_channels + 20`` channels:

* channels ``[0, z)`` — the object: its TSDF on the 64³ hand grid (metres, clipped to ±``trunc``, negative
  inside) divided by ``trunc``, encoded by :class:`ObjectAE` (a plain convolutional autoencoder, 64³ → 16³×z,
  KL-regularised as in latent diffusion; G-HOP uses a VQ of the same factor), its posterior mean multiplied by
  ``latent_scale`` (1 / the latents' standard deviation over the training set, measured after the
  autoencoder is trained, so the diffusion sees unit-variance data);
* channels ``[z, z + 20)`` — the hand: the skeletal distance field of :mod:`hoi_core.hand.skeletal` (squared
  distance of every cell centre to each of the 20 non-wrist keypoints, m²), clipped at ``hand_clip``
  ((7 cm)²) and mapped linearly to [−1, 1] (−1 on the joint, +1 at and beyond the clip).

``encode(tsdf, hand_pose, betas)`` and ``decode(x)`` go both ways; the hand is recovered from its channels by
:func:`hoi_core.hand.skeletal.fit_pose_to_field` (the clipped, dense objective).

**The denoiser** (:class:`UNet3D`): 16³ → 8³ → 4³ with ``unet_channels`` (32/64/96), ``n_res`` residual blocks
per level, self-attention only at 4³ (64 tokens), conditioned by FiLM on a sinusoidal time embedding plus a
learned category embedding (``n_categories`` + one *null* entry for classifier-free guidance; the condition is
dropped with probability ``cond_drop`` in training). No CLIP: a category is an index into
:data:`hoi_core.objects.CATEGORIES`.

**Diffusion** (:class:`Diffusion`): DDPM with ``timesteps`` linear betas and DDIM sampling with classifier-free
guidance. The network predicts v = √ᾱ ε − √(1−ᾱ) x₀ (Salimans & Ho) by default: G-HOP's released code predicts
ε, whose x₀ = (x_t − √(1−ᾱ) ε)/√ᾱ amplifies the network's error by up to 1/√ᾱ_T ≈ 220 at the noisy end — on
one memorised sample a small ε-network's x₀ error at t = 0.95 T was still ~7 000× the signal after 300 steps
(docs/ghop.md); ``prediction = "eps"`` keeps G-HOP's choice.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from hoi_core.errors import InputError
from hoi_core.geometry.grid import HAND_GRID_CENTER, HAND_GRID_SIDE

HAND_CHANNELS = 20   # the 20 non-wrist keypoints (G-HOP's released code)


@dataclass
class GHOPConfig:
    res: int = 64                    # object TSDF resolution on the hand grid
    latent_res: int = 16             # interaction-grid resolution (res / 4)
    z_channels: int = 4              # object latent channels
    ae_channels: tuple = (16, 16, 64)  # encoder widths at res/2, res/4, res/4; the decoder uses the last two
    kl_weight: float = 1e-6
    near_weight: float = 4.0         # extra L1 weight of cells inside the truncation band
    trunc: float = 0.02              # TSDF truncation (m)
    hand_clip: float = 0.0049        # (7 cm)² m²: skeletal-field clip
    unet_channels: tuple = (32, 64, 96)
    n_res: tuple = (1, 1, 2)         # residual blocks per level (16³, 8³, 4³)
    attn_heads: int = 4
    emb_dim: int = 128
    n_categories: int = 14           # len(hoi_core.objects.CATEGORIES); index n_categories = null
    cond_drop: float = 0.2
    timesteps: int = 1000
    beta_start: float = 1e-4
    beta_end: float = 0.02
    latent_scale: float = 1.0        # set from the trained autoencoder's latents
    latent_clip: float = 3.0         # DDIM clamps predicted object latents to ±this (unit-variance latents)
    prediction: str = "v"            # network target: v (= √ᾱ ε − √(1−ᾱ) x₀, default) or eps (G-HOP's code)
    grid_center: tuple = HAND_GRID_CENTER
    grid_side: float = HAND_GRID_SIDE

    @property
    def channels(self) -> int:
        return self.z_channels + HAND_CHANNELS

    def validate(self) -> "GHOPConfig":
        if self.res != 4 * self.latent_res:
            raise InputError(f"ghop config: res {self.res} must be 4 × latent_res {self.latent_res}")
        if self.latent_res % 4:
            raise InputError(f"ghop config: latent_res {self.latent_res} must be a multiple of 4 (two UNet downsamplings)")
        if len(self.ae_channels) != 3 or len(self.unet_channels) != 3 or len(self.n_res) != 3:
            raise InputError("ghop config: ae_channels, unet_channels and n_res need 3 entries each")
        if min(self.n_res) < 1:
            raise InputError("ghop config: n_res entries must be >= 1")
        if any(c % 8 for c in (*self.ae_channels, *self.unet_channels)):
            raise InputError("ghop config: channel widths must be multiples of 8 (GroupNorm)")
        if self.unet_channels[-1] % self.attn_heads:
            raise InputError("ghop config: unet_channels[-1] must be divisible by attn_heads")
        if not (self.trunc > 0 and self.hand_clip > 0 and 0 <= self.cond_drop < 1):
            raise InputError("ghop config: need trunc > 0, hand_clip > 0, 0 <= cond_drop < 1")
        if not (0 < self.beta_start < self.beta_end < 1) or self.timesteps < 2:
            raise InputError("ghop config: need 0 < beta_start < beta_end < 1 and timesteps >= 2")
        if not (self.latent_scale > 0 and math.isfinite(self.latent_scale)):
            raise InputError("ghop config: latent_scale must be a positive finite number")
        if self.prediction not in ("v", "eps"):
            raise InputError(f"ghop config: prediction {self.prediction!r}: choose v or eps")
        if not self.latent_clip > 0:
            raise InputError("ghop config: latent_clip must be > 0")
        return self

    def grid(self, res: int | None = None):
        from hoi_core.geometry.grid import GridSpec
        return GridSpec(res=int(res or self.res), center=tuple(self.grid_center), side=float(self.grid_side))


GHOP_PRESETS = {
    "cpu": GHOPConfig(),
    # tests and smoke runs: 32³ TSDF, 8³ interaction grid
    "tiny": GHOPConfig(res=32, latent_res=8, z_channels=2, ae_channels=(8, 16, 16), unet_channels=(16, 16, 32),
                       n_res=(1, 1, 1), attn_heads=2, emb_dim=32, timesteps=100),
}


def ghop_config(preset_or_dict="cpu", **overrides) -> GHOPConfig:
    from hoi_core.models.configs import _preset
    return _preset(GHOP_PRESETS, GHOPConfig, "ghop", preset_or_dict, overrides)


def _gn(c: int) -> nn.GroupNorm:
    return nn.GroupNorm(8, c)


# ---------------------------------------------------------------------------------------------------- object AE
class VoxelShuffle(nn.Module):
    """×2 upsampling: a 1×1×1 convolution to 8·cout channels, each cell's 8 children laid out in 2×2×2
    (the 3D pixel shuffle; cheaper than a transposed convolution, whose backward pass is slow on CPU)."""

    def __init__(self, cin: int, cout: int):
        super().__init__()
        self.cout = cout
        self.conv = nn.Conv3d(cin, 8 * cout, 1)

    def forward(self, x):
        B, _, X, Y, Z = x.shape
        h = self.conv(x).view(B, self.cout, 2, 2, 2, X, Y, Z)
        return h.permute(0, 1, 5, 2, 6, 3, 7, 4).reshape(B, self.cout, 2 * X, 2 * Y, 2 * Z)


class ObjectAE(nn.Module):
    """TSDF (B, 1, R, R, R) in units of the truncation → posterior (mean, log-variance) (B, z, R/4, ...) → TSDF."""

    def __init__(self, cfg: GHOPConfig):
        super().__init__()
        c0, c1, c2 = cfg.ae_channels
        z = cfg.z_channels
        self.cfg = cfg
        # strided convolutions only (no convolution at the full 64³ resolution: it dominated the cost on CPU)
        self.enc = nn.Sequential(
            nn.Conv3d(1, c0, 4, stride=2, padding=1), _gn(c0), nn.SiLU(),
            nn.Conv3d(c0, c1, 4, stride=2, padding=1), _gn(c1), nn.SiLU(),
            nn.Conv3d(c1, c2, 3, padding=1), _gn(c2), nn.SiLU(),
            nn.Conv3d(c2, 2 * z, 1))
        self.dec = nn.Sequential(
            nn.Conv3d(z, c2, 3, padding=1), _gn(c2), nn.SiLU(),
            nn.Conv3d(c2, c2, 3, padding=1), _gn(c2), nn.SiLU(),
            VoxelShuffle(c2, c1), _gn(c1), nn.SiLU(),
            nn.Conv3d(c1, c1, 3, padding=1), _gn(c1), nn.SiLU(),
            VoxelShuffle(c1, 1))

    def posterior(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        mu, logvar = self.enc(x).chunk(2, dim=1)
        return mu, logvar.clamp(-30.0, 20.0)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """The posterior mean (the latent the prior is trained on)."""
        return self.posterior(x)[0]

    def decode(self, z: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.dec(z))

    def loss(self, x: torch.Tensor, generator=None) -> tuple[torch.Tensor, dict]:
        mu, logvar = self.posterior(x)
        z = mu + torch.randn(mu.shape, generator=generator).to(mu) * (0.5 * logvar).exp()
        y = self.decode(z)
        w = 1.0 + self.cfg.near_weight * (x.abs() < 0.999).to(x.dtype)
        rec = (w * (y - x).abs()).sum() / w.sum()
        kl = 0.5 * (mu.pow(2) + logvar.exp() - 1.0 - logvar).sum() / x.shape[0]
        loss = rec + self.cfg.kl_weight * kl
        with torch.no_grad():
            sign = ((y < 0) == (x < 0)).float().mean()
        return loss, {"loss": float(loss.detach()), "l1": float(rec.detach()), "kl": float(kl.detach()), "sign_acc": float(sign)}


# ---------------------------------------------------------------------------------------------------- UNet
def timestep_embedding(t: torch.Tensor, dim: int) -> torch.Tensor:
    half = dim // 2
    freqs = torch.exp(-math.log(10000.0) * torch.arange(half, dtype=torch.float32, device=t.device) / half)
    a = t.float()[:, None] * freqs[None]
    return torch.cat([torch.cos(a), torch.sin(a)], dim=-1)


class ResBlock(nn.Module):
    def __init__(self, cin: int, cout: int, emb_dim: int):
        super().__init__()
        self.n1, self.c1 = _gn(cin), nn.Conv3d(cin, cout, 3, padding=1)
        self.film = nn.Linear(emb_dim, 2 * cout)
        self.n2, self.c2 = _gn(cout), nn.Conv3d(cout, cout, 3, padding=1)
        nn.init.zeros_(self.c2.weight)
        nn.init.zeros_(self.c2.bias)
        self.skip = nn.Conv3d(cin, cout, 1) if cin != cout else nn.Identity()

    def forward(self, x, emb):
        h = self.c1(F.silu(self.n1(x)))
        s, b = self.film(emb)[:, :, None, None, None].chunk(2, dim=1)
        h = self.n2(h) * (1 + s) + b
        return self.skip(x) + self.c2(F.silu(h))


class Attention(nn.Module):
    def __init__(self, c: int, heads: int):
        super().__init__()
        self.norm = _gn(c)
        self.attn = nn.MultiheadAttention(c, heads, batch_first=True)

    def forward(self, x):
        B, C = x.shape[:2]
        h = self.norm(x).flatten(2).transpose(1, 2)
        h = self.attn(h, h, h, need_weights=False)[0]
        return x + h.transpose(1, 2).reshape(x.shape)


class UNet3D(nn.Module):
    """ε-predictor over (B, C, L, L, L) interaction grids, conditioned on time and a category index."""

    def __init__(self, cfg: GHOPConfig):
        super().__init__()
        self.cfg = cfg
        c0, c1, c2 = cfg.unet_channels
        E = cfg.emb_dim
        self.time = nn.Sequential(nn.Linear(E, E), nn.SiLU(), nn.Linear(E, E))
        self.category = nn.Embedding(cfg.n_categories + 1, E)   # the last entry is the null condition
        nn.init.normal_(self.category.weight, std=0.02)
        self.inp = nn.Conv3d(cfg.channels, c0, 3, padding=1)
        chans = (c0, c1, c2)
        self.down = nn.ModuleList()
        self.downsample = nn.ModuleList()
        cin = c0
        for lvl, c in enumerate(chans):
            blocks = nn.ModuleList()
            for _ in range(cfg.n_res[lvl]):
                blocks.append(ResBlock(cin, c, E))
                cin = c
            self.down.append(blocks)
            if lvl < 2:
                self.downsample.append(nn.Conv3d(c, c, 3, stride=2, padding=1))
        self.down_attn = nn.ModuleList([Attention(c2, cfg.attn_heads) for _ in range(cfg.n_res[2])])
        self.mid1, self.mid_attn, self.mid2 = ResBlock(c2, c2, E), Attention(c2, cfg.attn_heads), ResBlock(c2, c2, E)
        self.up = nn.ModuleList()
        self.upsample = nn.ModuleList()
        for lvl in (2, 1, 0):
            c = chans[lvl]
            blocks = nn.ModuleList()
            for i in range(cfg.n_res[lvl]):
                blocks.append(ResBlock(cin + (c if i == 0 else 0), c, E))
                cin = c
            self.up.append(blocks)
            if lvl > 0:
                self.upsample.append(nn.Conv3d(c, chans[lvl - 1], 3, padding=1))
                cin = chans[lvl - 1]
        self.up_attn = nn.ModuleList([Attention(c2, cfg.attn_heads) for _ in range(cfg.n_res[2])])
        self.out_norm = _gn(c0)
        self.out = nn.Conv3d(c0, cfg.channels, 3, padding=1)
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, x: torch.Tensor, t: torch.Tensor, category: torch.Tensor) -> torch.Tensor:
        emb = self.time(timestep_embedding(t, self.cfg.emb_dim)) + self.category(category)
        emb = F.silu(emb)
        h = self.inp(x)
        skips = []
        for lvl, blocks in enumerate(self.down):
            for i, b in enumerate(blocks):
                h = b(h, emb)
                if lvl == 2:
                    h = self.down_attn[i](h)
            skips.append(h)
            if lvl < 2:
                h = self.downsample[lvl](h)
        h = self.mid2(self.mid_attn(self.mid1(h, emb)), emb)
        for j, blocks in enumerate(self.up):
            lvl = 2 - j
            h = torch.cat([h, skips[lvl]], dim=1)
            for i, b in enumerate(blocks):
                h = b(h, emb)
                if lvl == 2:
                    h = self.up_attn[i](h)
            if lvl > 0:
                h = self.upsample[j](F.interpolate(h, scale_factor=2, mode="nearest"))
        return self.out(F.silu(self.out_norm(h)))


# ---------------------------------------------------------------------------------------------------- diffusion
class Diffusion:
    """DDPM noise schedule: linear betas from ``beta_start`` to ``beta_end`` for 1000 steps, scaled by
    1000 / ``timesteps`` for other lengths (so ᾱ at the last step is ~4e-5 whatever the length)."""

    def __init__(self, cfg: GHOPConfig, device=None):
        self.T = cfg.timesteps
        k = 1000.0 / cfg.timesteps            # the linear schedule is defined for 1000 steps (improved DDPM's scaling)
        betas = torch.linspace(cfg.beta_start * k, min(cfg.beta_end * k, 0.999), cfg.timesteps, dtype=torch.float64)
        self.alphas_cumprod = torch.cumprod(1.0 - betas, 0).to(torch.float32)
        if device is not None:
            self.alphas_cumprod = self.alphas_cumprod.to(device)

    def abar(self, t: torch.Tensor) -> torch.Tensor:
        return self.alphas_cumprod.to(t.device)[t].view(-1, 1, 1, 1, 1)

    def q_sample(self, x0, t, noise):
        a = self.abar(t)
        return a.sqrt() * x0 + (1 - a).sqrt() * noise

    def x0_from_eps(self, x_t, t, eps):
        a = self.abar(t)
        return (x_t - (1 - a).sqrt() * eps) / a.sqrt()

    def timesteps(self, steps: int) -> list[int]:
        """The DDIM schedule, from T−1 down to 0."""
        steps = max(1, min(int(steps), self.T))
        return [int(round(x)) for x in np.linspace(self.T - 1, 0, steps)]


class GHOP(nn.Module):
    """The prior: object autoencoder + denoiser, with the interaction-grid encode/decode."""

    def __init__(self, cfg: GHOPConfig, ae: ObjectAE | None = None):
        super().__init__()
        self.cfg = cfg.validate()
        self.ae = ae if ae is not None else ObjectAE(cfg)
        self.unet = UNet3D(cfg)
        self.diffusion = Diffusion(cfg)
        self._hand = None

    # ------------------------------------------------------------------ interaction grid
    @property
    def null_category(self) -> int:
        return self.cfg.n_categories

    def hand_model(self):
        if self._hand is None:
            from hoi_core.hand import HandModel
            self._hand = HandModel.builtin("right")
        return self._hand

    def hand_field(self, hand_pose: torch.Tensor, betas: torch.Tensor | None = None, model=None) -> torch.Tensor:
        """(B, 45) articulation (+ shape) → (B, 20, L, L, L) hand channels in [−1, 1] (differentiable)."""
        from hoi_core.hand.skeletal import field_joints, skeletal_field

        model = model or self.hand_model()
        hp = hand_pose.to(model.template.dtype)
        be = None if betas is None else betas.to(model.template.dtype)
        J = field_joints(model, model.keypoints(hp, be))
        H = skeletal_field(J, self.cfg.grid(self.cfg.latent_res), clip=self.cfg.hand_clip)
        return H / self.cfg.hand_clip * 2.0 - 1.0

    def field_m2(self, hand_channels: torch.Tensor) -> torch.Tensor:
        """Hand channels in [−1, 1] → clipped squared distances (m²)."""
        return (hand_channels.clamp(-1, 1) + 1.0) * 0.5 * self.cfg.hand_clip

    def encode_object(self, tsdf_m: torch.Tensor) -> torch.Tensor:
        """(B, R, R, R) TSDF in metres → (B, z, L, L, L) scaled latents."""
        x = (tsdf_m / self.cfg.trunc).clamp(-1, 1)[:, None]
        return self.ae.encode(x) * self.cfg.latent_scale

    def decode_object(self, z: torch.Tensor) -> torch.Tensor:
        """Scaled latents → (B, R, R, R) TSDF in metres."""
        return self.ae.decode(z / self.cfg.latent_scale)[:, 0] * self.cfg.trunc

    def encode(self, tsdf_m: torch.Tensor, hand_pose: torch.Tensor, betas: torch.Tensor | None = None) -> torch.Tensor:
        """Object TSDF (B, R³, metres) + hand (B, 45) [+ betas (B, 10)] → interaction grid (B, C, L, L, L)."""
        z = self.encode_object(tsdf_m)
        return torch.cat([z, self.hand_field(hand_pose, betas).to(z.dtype)], dim=1)

    def decode(self, x: torch.Tensor, fit_hand: bool = True, fit_betas: bool = True, steps: int = 300) -> dict:
        """Interaction grid → {"tsdf" (B, R³) metres, "field" (B, 20, L³) m², and with ``fit_hand``
        "hand_pose" (B, 45), "betas" (B, 10), "joints" (B, 21, 3) hand frame, "field_loss" (B,)}."""
        from hoi_core.hand.skeletal import fit_pose_to_field

        z, h = x[:, :self.cfg.z_channels], x[:, self.cfg.z_channels:]
        with torch.no_grad():
            out = {"tsdf": self.decode_object(z), "field": self.field_m2(h)}
        if fit_hand:
            with torch.enable_grad():
                fit = fit_pose_to_field(out["field"].detach().double(), self.cfg.grid(self.cfg.latent_res),
                                        self.hand_model(), steps=steps, method="dense", fit_betas=fit_betas,
                                        reg=1e-6, polish=50, clip=self.cfg.hand_clip)
            out.update(hand_pose=fit.hand_pose, betas=fit.betas, joints=fit.joints, field_loss=fit.loss)
        return out

    # ------------------------------------------------------------------ training and sampling
    def loss(self, x0: torch.Tensor, category: torch.Tensor, generator=None) -> tuple[torch.Tensor, dict]:
        """MSE of the network's target (``prediction``: v or ε) at a uniform timestep; the condition is
        dropped with probability ``cond_drop``."""
        B = x0.shape[0]
        dev = x0.device
        t = torch.randint(0, self.cfg.timesteps, (B,), generator=generator).to(dev)
        noise = torch.randn(x0.shape, generator=generator).to(dev)
        drop = torch.rand(B, generator=generator).to(dev) < self.cfg.cond_drop
        cat = torch.where(drop, torch.full_like(category, self.null_category), category)
        out = self.unet(self.diffusion.q_sample(x0, t, noise), t, cat)
        if self.cfg.prediction == "v":
            a = self.diffusion.abar(t)
            target = a.sqrt() * noise - (1 - a).sqrt() * x0
        else:
            target = noise
        err = (out - target) ** 2
        zc = self.cfg.z_channels
        loss = err.mean()
        return loss, {"loss": float(loss.detach()), "mse_object": float(err[:, :zc].detach().mean()),
                      "mse_hand": float(err[:, zc:].detach().mean())}

    def raw(self, x: torch.Tensor, t: torch.Tensor, category: torch.Tensor, guidance: float = 1.0) -> torch.Tensor:
        """The guided network output: o_u + w (o_c − o_u) (w = 1: the conditional one; w = 0: unconditional).
        x₀ and ε are linear in the output for a given x_t, so guiding it guides both."""
        if guidance == 1.0:
            return self.unet(x, t, category)
        null = torch.full_like(category, self.null_category)
        if guidance == 0.0:
            return self.unet(x, t, null)
        o = self.unet(torch.cat([x, x]), torch.cat([t, t]), torch.cat([category, null]))
        oc, ou = o.chunk(2)
        return ou + guidance * (oc - ou)

    def predict(self, x: torch.Tensor, t: torch.Tensor, category: torch.Tensor, guidance: float = 1.0):
        """(x₀, ε) predicted from x_t (guided)."""
        o = self.raw(x, t, category, guidance)
        a = self.diffusion.abar(t)
        if self.cfg.prediction == "v":
            return a.sqrt() * x - (1 - a).sqrt() * o, (1 - a).sqrt() * x + a.sqrt() * o
        return (x - (1 - a).sqrt() * o) / a.sqrt(), o

    def clamp_x0(self, x0: torch.Tensor) -> torch.Tensor:
        zc, c = self.cfg.z_channels, self.cfg.latent_clip
        return torch.cat([x0[:, :zc].clamp(-c, c), x0[:, zc:].clamp(-1, 1)], 1)

    @torch.no_grad()
    def sample(self, category: torch.Tensor, steps: int = 50, guidance: float = 2.0, generator=None,
               x_T: torch.Tensor | None = None, predict_x0=None) -> torch.Tensor:
        """DDIM (η = 0) from noise to interaction grids (B, C, L, L, L); deterministic for a seeded generator.
        ``predict_x0(x, t) → x₀`` replaces the network (tests pass the exact x₀ of a known sample)."""
        L = self.cfg.latent_res
        B = category.shape[0]
        dev = next(self.parameters()).device
        x = x_T if x_T is not None else torch.randn((B, self.cfg.channels, L, L, L), generator=generator).to(dev)
        ts = self.diffusion.timesteps(steps)
        ac = self.diffusion.alphas_cumprod.to(dev)
        for i, t in enumerate(ts):
            tt = torch.full((B,), t, dtype=torch.long, device=dev)
            x0 = predict_x0(x, tt) if predict_x0 is not None else self.predict(x, tt, category.to(dev), guidance)[0]
            x0 = self.clamp_x0(x0)
            a_t = ac[t]
            a_prev = ac[ts[i + 1]] if i + 1 < len(ts) else torch.ones((), device=dev)
            e = (x - a_t.sqrt() * x0) / (1 - a_t).sqrt()          # ε consistent with the clamped x₀
            x = a_prev.sqrt() * x0 + (1 - a_prev).sqrt() * e
        return x

    # ------------------------------------------------------------------ files
    def save(self, path, info: dict | None = None) -> None:
        from hoi_core.models.checkpoint import save_checkpoint
        from hoi_core.models.configs import to_dict
        save_checkpoint(path, "ghop", to_dict(self.cfg), self.state_dict(), info)

    @classmethod
    def load(cls, path) -> tuple["GHOP", dict]:
        from hoi_core.models.checkpoint import load_checkpoint
        meta, tensors = load_checkpoint(path, kind="ghop")
        model = cls(ghop_config(meta["config"]))
        try:
            model.load_state_dict(tensors, strict=True)        # float16 (shipped) tensors are cast to float32
        except RuntimeError as e:
            raise InputError(f"checkpoint {path}: tensors do not match its ghop config ({e})") from None
        return model.eval(), meta


def export_half(src, dst) -> dict:
    """Write checkpoint ``src`` with float16 tensors to ``dst`` (the shipped file: half the size; loading casts
    back to float32). Returns the header's info. Training checkpoints stay float32 (``--resume`` is exact)."""
    from hoi_core.models.checkpoint import load_checkpoint, save_checkpoint
    meta, tensors = load_checkpoint(src, kind="ghop")
    half = {k: (v.half() if v.is_floating_point() else v) for k, v in tensors.items()}
    info = {**meta["info"], "exported_from": str(src), "dtype": "float16"}
    save_checkpoint(dst, "ghop", meta["config"], half, info)
    return info


def save_ae(ae: ObjectAE, path, info: dict | None = None) -> None:
    from hoi_core.models.checkpoint import save_checkpoint
    from hoi_core.models.configs import to_dict
    save_checkpoint(path, "ghop-ae", to_dict(ae.cfg), ae.state_dict(), info)


def load_ae(path) -> tuple[ObjectAE, dict]:
    from hoi_core.models.checkpoint import load_checkpoint
    meta, tensors = load_checkpoint(path, kind="ghop-ae")
    ae = ObjectAE(ghop_config(meta["config"]))
    try:
        ae.load_state_dict(tensors, strict=True)
    except RuntimeError as e:
        raise InputError(f"checkpoint {path}: tensors do not match its ghop-ae config ({e})") from None
    return ae.eval(), meta


def n_parameters(module: nn.Module) -> int:
    return sum(p.numel() for p in module.parameters())


__all__ = ["GHOPConfig", "GHOP_PRESETS", "ghop_config", "ObjectAE", "UNet3D", "Diffusion", "GHOP", "save_ae",
           "load_ae", "export_half", "HAND_CHANNELS"]
