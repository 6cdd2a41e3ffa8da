"""Patchwise VQ-VAE (P-VQ-VAE) for hand or object TSDFs in the hand-frame grid (SVHO §3.1, AutoSDF).

Pipeline for one TSDF grid s (R³, metres, negative inside, clipped to ±trunc):

1. normalise: x = s / trunc ∈ [-1, 1];
2. split into (R/P)³ patches of P³ voxels; each patch is encoded *alone* by a 3D conv stack into
   z_e ∈ R^V (patches are reshaped into the batch axis, so no receptive field crosses a patch border);
3. quantise to the nearest of K codebook entries (Eq. 1), straight-through gradient;
4. decode: 3×3×3 convolutions mix the codes across neighbouring patches (residual), the mixed code cube
   is trilinearly interpolated at each query point p (``grid_sample``: the continuous form of "upsample
   to R³ and look up M(p)"), and a 5-layer MLP D(e, p) predicts the normalised SDF;
5. loss (Eq. 2): L1(ŝ, s) + ||sg[z_e] − e||² + β ||z_e − sg[e]||².

Codes are placed at patch centres: the code cube is a grid of (R/P)³ cells over the same cube, sampled
with ``align_corners=False``. Query points are in the normalised grid frame ``n``: the cube spans
[-1, 1]³ and voxel (i, j, k) of an R³ grid has its centre at (idx + 0.5) / R · 2 − 1 (index order x, y, z).

Dead-code restart (Jukebox): every ``restart_interval`` batches, codes unused since the last check are
re-initialised from random encoder outputs of the current batch; the interval doubles after each
restart (SVHO §4.2).

The empty-space code: the code the encoder assigns to an all-(+trunc) patch. After training it is moved
to index 0 (rows swapped, an exact re-labelling) by :meth:`PVQVAE.canonicalise_empty_code`, so SVHO's
weighted cross-entropy can give index 0 its special weight.
"""
from __future__ import annotations

import math

import torch
import torch.nn as nn
import torch.nn.functional as F

from hoi_core.geometry.grid_torch import decode_near, sample_grid, voxel_centres_n  # noqa: F401 (re-exported)
from hoi_core.models.configs import PVQVAEConfig, pvqvae_config, to_dict

KIND = "pvqvae"


def sample_queries(x_norm: torch.Tensor, n: int, near_frac: float = 0.5,
                   generator: torch.Generator | None = None):
    """Query voxels for the L1 loss: ``near_frac`` of them from voxels with |x| < 1 (inside the
    truncation band), the rest uniform. x_norm (B, R, R, R) → (pts_n (B, n, 3), gt (B, n))."""
    B, R = x_norm.shape[0], x_norm.shape[1]
    flat = x_norm.reshape(B, -1)
    n_near = int(round(n * near_frac))
    idx = torch.randint(0, R ** 3, (B, n), generator=generator)
    if n_near:
        for b in range(B):
            band = (flat[b].abs() < 0.999).nonzero().flatten()
            if band.numel():
                pick = torch.randint(0, band.numel(), (n_near,), generator=generator)
                idx[b, :n_near] = band[pick]
    i, j, k = idx // (R * R), (idx // R) % R, idx % R
    pts = (torch.stack([i, j, k], -1).float() + 0.5) / R * 2.0 - 1.0
    return pts, torch.gather(flat, 1, idx)


class PatchEncoder(nn.Module):
    """Encodes (N, 1, P, P, P) patches into (N, V): log2(P) stride-2 stages, then a 1×1×1 projection."""

    def __init__(self, cfg: PVQVAEConfig):
        super().__init__()
        layers: list[nn.Module] = []
        cin = 1
        for c in cfg.enc_channels:
            if cfg.enc_kernel == 2:
                layers.append(nn.Conv3d(cin, c, 2, stride=2))
            else:  # AutoSDF-like overlapping kernels; replicate padding stays inside the patch
                layers.append(nn.Conv3d(cin, c, 4, stride=2, padding=1, padding_mode="replicate"))
            layers.append(nn.LeakyReLU(0.1))
            cin = c
        layers.append(nn.Conv3d(cin, cfg.V, 1))
        self.net = nn.Sequential(*layers)

    def forward(self, patches: torch.Tensor) -> torch.Tensor:
        return self.net(patches).flatten(1)


class Quantizer(nn.Module):
    def __init__(self, K: int, V: int, restart_interval: int):
        super().__init__()
        self.codebook = nn.Parameter(torch.empty(K, V).uniform_(-1.0 / K, 1.0 / K))
        self.register_buffer("usage", torch.zeros(K))
        self.register_buffer("since_check", torch.zeros((), dtype=torch.long))
        self.register_buffer("interval", torch.tensor(int(restart_interval), dtype=torch.long))
        self.register_buffer("n_restarts", torch.zeros((), dtype=torch.long))

    def nearest(self, z: torch.Tensor) -> torch.Tensor:
        """Indices of the nearest codebook entries (Eq. 1) for z (N, V)."""
        e = self.codebook
        d = (z * z).sum(1, keepdim=True) - 2.0 * z @ e.t() + (e * e).sum(1)[None]
        return d.argmin(1)

    def forward(self, z: torch.Tensor):
        idx = self.nearest(z.detach())
        e = self.codebook[idx]
        loss_codebook = F.mse_loss(e, z.detach())
        loss_commit = F.mse_loss(z, e.detach())
        zq = z + (e - z).detach()
        if self.training:
            self.usage += torch.bincount(idx, minlength=self.usage.numel()).to(self.usage)
        return zq, idx, loss_codebook, loss_commit

    @torch.no_grad()
    def step_restart(self, z: torch.Tensor, generator: torch.Generator | None = None) -> int:
        """Count one batch; at the check interval restart dead codes from rows of z (N, V).

        Returns the number of codes restarted (0 most batches)."""
        self.since_check += 1
        if int(self.since_check) < int(self.interval):
            return 0
        dead = (self.usage == 0).nonzero().flatten()
        n = int(dead.numel())
        if n:
            pick = torch.randint(0, z.shape[0], (n,), generator=generator)
            noise = torch.randn(n, z.shape[1], generator=generator) * (z.std() * 0.01 + 1e-6)
            self.codebook.data[dead] = z[pick].to(self.codebook) + noise.to(self.codebook)
            self.interval *= 2
            self.n_restarts += 1
        self.usage.zero_()
        self.since_check.zero_()
        return n


class FourierPos(nn.Module):
    def __init__(self, n_freqs: int):
        super().__init__()
        self.register_buffer("freqs", (2.0 ** torch.arange(n_freqs)) * math.pi, persistent=False)
        self.dim = 3 + 6 * n_freqs

    def forward(self, p: torch.Tensor) -> torch.Tensor:
        if self.freqs.numel() == 0:
            return p
        a = p[..., None] * self.freqs  # (..., 3, F)
        return torch.cat([p, torch.sin(a).flatten(-2), torch.cos(a).flatten(-2)], dim=-1)


class CodeDecoder(nn.Module):
    """Mixing convolutions over the code cube, trilinear lookup at p, 5-layer MLP D(e, p)."""

    def __init__(self, cfg: PVQVAEConfig):
        super().__init__()
        mix: list[nn.Module] = []
        for i in range(cfg.mix_layers):
            mix += [nn.Conv3d(cfg.V, cfg.V, 3, padding=1, padding_mode="replicate")]
            if i < cfg.mix_layers - 1:
                mix.append(nn.LeakyReLU(0.1))
        self.mix = nn.Sequential(*mix)
        self.pos = FourierPos(cfg.pos_freqs)
        dims = [cfg.V + self.pos.dim] + [cfg.mlp_width] * (cfg.mlp_layers - 1) + [1]
        mlp: list[nn.Module] = []
        for i in range(len(dims) - 1):
            mlp.append(nn.Linear(dims[i], dims[i + 1]))
            if i < len(dims) - 2:
                mlp.append(nn.LeakyReLU(0.1))
        self.mlp = nn.Sequential(*mlp)

    def mixed(self, codes: torch.Tensor) -> torch.Tensor:
        return codes + self.mix(codes) if len(self.mix) else codes

    def query(self, mixed: torch.Tensor, pts_n: torch.Tensor) -> torch.Tensor:
        e = sample_grid(mixed, pts_n)
        return self.mlp(torch.cat([e, self.pos(pts_n)], dim=-1)).squeeze(-1)


class PVQVAE(nn.Module):
    kind = KIND

    def __init__(self, cfg: PVQVAEConfig | dict | str = "cpu"):
        super().__init__()
        if not isinstance(cfg, PVQVAEConfig):
            cfg = pvqvae_config(cfg)
        self.cfg = cfg.validate()
        self.encoder = PatchEncoder(cfg)
        self.quantizer = Quantizer(cfg.K, cfg.V, cfg.restart_interval)
        self.decoder = CodeDecoder(cfg)

    # -- data ------------------------------------------------------------------------------------
    def normalise(self, tsdf_m: torch.Tensor) -> torch.Tensor:
        return (tsdf_m / self.cfg.trunc).clamp(-1.0, 1.0)

    def check_input(self, x: torch.Tensor, name: str = "tsdf") -> None:
        R = self.cfg.res
        if x.ndim != 4 or tuple(x.shape[1:]) != (R, R, R):
            from hoi_core.errors import InputError
            raise InputError(f"{name}: expected shape (B, {R}, {R}, {R}) for this P-VQ-VAE, got {tuple(x.shape)}")

    # -- encoder ---------------------------------------------------------------------------------
    def encode(self, x_norm: torch.Tensor) -> torch.Tensor:
        """x_norm (B, R, R, R) → continuous latent cube z_e (B, V, n, n, n), each patch on its own."""
        B = x_norm.shape[0]
        P, n = self.cfg.patch, self.cfg.n_patches
        p = x_norm.reshape(B, n, P, n, P, n, P).permute(0, 1, 3, 5, 2, 4, 6)
        z = self.encoder(p.reshape(B * n ** 3, 1, P, P, P))
        return z.reshape(B, n, n, n, -1).permute(0, 4, 1, 2, 3).contiguous()

    def quantise(self, z_e: torch.Tensor):
        B, V, n = z_e.shape[0], z_e.shape[1], z_e.shape[2]
        flat = z_e.permute(0, 2, 3, 4, 1).reshape(-1, V)
        zq, idx, l_cb, l_commit = self.quantizer(flat)
        zq = zq.reshape(B, n, n, n, V).permute(0, 4, 1, 2, 3)
        return zq, idx.reshape(B, n, n, n), l_cb, l_commit, flat

    def codes_from_indices(self, idx: torch.Tensor) -> torch.Tensor:
        """(B, n, n, n) int → (B, V, n, n, n) codebook entries."""
        return self.quantizer.codebook[idx].permute(0, 4, 1, 2, 3)

    @torch.no_grad()
    def encode_indices(self, tsdf_m: torch.Tensor) -> torch.Tensor:
        """TSDF grids in metres (B, R, R, R) → discrete latent cubes (B, n, n, n)."""
        self.check_input(tsdf_m)
        z = self.encode(self.normalise(tsdf_m))
        flat = z.permute(0, 2, 3, 4, 1).reshape(-1, self.cfg.V)
        return self.quantizer.nearest(flat).reshape(z.shape[0], *z.shape[2:])

    # -- decoder ---------------------------------------------------------------------------------
    def decode_points(self, codes: torch.Tensor, pts_n: torch.Tensor) -> torch.Tensor:
        """Normalised SDF (units of trunc) at pts_n (B, M, 3) from codes (B, V, n, n, n)."""
        return self.decoder.query(self.decoder.mixed(codes), pts_n)

    def forward(self, x_norm: torch.Tensor, pts_n: torch.Tensor):
        """Training forward: returns (pred (B, M), idx (B, n, n, n), loss_codebook, loss_commit, z_flat)."""
        z_e = self.encode(x_norm)
        zq, idx, l_cb, l_commit, flat = self.quantise(z_e)
        pred = self.decode_points(zq, pts_n)
        return pred, idx, l_cb, l_commit, flat

    def loss(self, x_norm: torch.Tensor, pts_n: torch.Tensor, gt: torch.Tensor):
        pred, idx, l_cb, l_commit, flat = self(x_norm, pts_n)
        l_sdf = (pred - gt).abs().mean()
        total = l_sdf + l_cb + self.cfg.beta * l_commit
        logs = {"l1": float(l_sdf.detach()), "codebook": float(l_cb.detach()), "commit": float(l_commit.detach())}
        return total, logs, flat

    @torch.no_grad()
    def decode_grid(self, codes: torch.Tensor, res: int | None = None, mode: str = "near",
                    chunk: int = 131072, stats: dict | None = None) -> torch.Tensor:
        """Decode one code cube (V, n, n, n) or (1, V, n, n, n) to an res³ TSDF in metres.

        ``mode="dense"`` evaluates the MLP at every voxel. ``mode="near"`` (default) goes coarse to
        fine: a 16³ (or coarser) dense pass, then at each doubling only voxels whose upsampled value is
        within ~1.5 coarse voxels of the surface are evaluated; the others keep the upsampled value
        (far from the surface its sign is all marching cubes needs). ``stats`` receives point counts.
        """
        res = int(res or self.cfg.res)
        if codes.ndim == 4:
            codes = codes[None]
        mixed = self.decoder.mixed(codes)

        def ev(pts: torch.Tensor) -> torch.Tensor:
            out = [self.decoder.query(mixed, pts[i:i + chunk][None])[0] for i in range(0, pts.shape[0], chunk)]
            return torch.cat(out) if out else pts.new_zeros(0)

        if mode == "dense":
            vals = ev(voxel_centres_n(res, codes.device)).reshape(res, res, res)
            if stats is not None:
                stats["points"] = res ** 3
            return (vals.clamp(-1, 1) * self.cfg.trunc)
        if mode != "near":
            raise ValueError(f"decode mode {mode!r}: choose 'near' or 'dense'")
        vals = decode_near(ev, res, self.cfg.grid_side / self.cfg.trunc, codes.device, stats)
        return vals * self.cfg.trunc

    # -- empty-space code ------------------------------------------------------------------------
    @torch.no_grad()
    def empty_code(self) -> int:
        """Index of the code the encoder gives an all-(+trunc) patch (empty space)."""
        P = self.cfg.patch
        was = self.training
        self.eval()
        z = self.encoder(torch.ones(1, 1, P, P, P))
        self.train(was)
        return int(self.quantizer.nearest(z)[0])

    @torch.no_grad()
    def canonicalise_empty_code(self) -> int:
        """Swap codebook rows so that the empty-space code is index 0 (an exact re-labelling).

        Returns the index it had before the swap."""
        e = self.empty_code()
        if e != 0:
            q = self.quantizer
            for t in (q.codebook.data, q.usage):
                row = t[e].clone()
                t[e] = t[0]
                t[0] = row
        return e

    # -- checkpoint ------------------------------------------------------------------------------
    def state_tensors(self) -> dict:
        return dict(self.state_dict())

    def save(self, path, info: dict | None = None) -> None:
        from hoi_core.models.checkpoint import save_checkpoint
        info = dict(info or {})
        info["empty_code"] = self.empty_code()
        save_checkpoint(path, KIND, to_dict(self.cfg), self.state_tensors(), info)

    @classmethod
    def from_tensors(cls, config: dict, tensors: dict, where: str = "checkpoint") -> "PVQVAE":
        from hoi_core.errors import InputError
        model = cls(pvqvae_config(config))
        try:
            model.load_state_dict(tensors, strict=True)
        except RuntimeError as e:
            raise InputError(f"{where}: tensors do not match the P-VQ-VAE config ({str(e).splitlines()[0]})") from None
        return model.eval()

    @classmethod
    def load(cls, path) -> tuple["PVQVAE", dict]:
        from hoi_core.models.checkpoint import load_checkpoint
        meta, tensors = load_checkpoint(path, kind=KIND)
        return cls.from_tensors(meta["config"], tensors, where=f"checkpoint {path}"), meta
