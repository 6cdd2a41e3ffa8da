"""Checkpoints: one ``.safetensors`` file whose metadata holds the JSON config (never pickle).

Metadata key ``hoi`` is a JSON object::

    {"format": "hoi-checkpoint", "version": 1, "kind": "pvqvae" | "svho",
     "config": {...}, "info": {...}}

``info`` carries free-form facts (training step, dataset, part, timings, empty-space code). An SVHO
checkpoint also embeds its two autoencoders under tensor prefixes ``ae_hand.`` / ``ae_object.`` with
their configs in ``info["ae_hand"]`` / ``info["ae_object"]``, so one file reconstructs end to end.

Writes go through :mod:`hoi_core.atomic` (a temporary file in the same folder, moved into place).
"""
from __future__ import annotations

import json
from pathlib import Path

from hoi_core import atomic
from hoi_core.errors import InputError

FORMAT = "hoi-checkpoint"
VERSION = 1


def atomic_save_tensors(tensors: dict, path, metadata: dict | None = None) -> None:
    """Write a safetensors file atomically (:func:`hoi_core.atomic.write_with`)."""
    from safetensors.torch import save_file

    clean = {k: v.detach().contiguous().cpu() for k, v in tensors.items()}
    atomic.write_with(path, lambda tmp: save_file(clean, tmp, metadata=metadata))


#: Old name of :func:`hoi_core.atomic.write_text`, kept for old imports; new code uses hoi_core.atomic.
atomic_write_text = atomic.write_text


def save_checkpoint(path, kind: str, config: dict, tensors: dict, info: dict | None = None) -> None:
    meta = {"format": FORMAT, "version": VERSION, "kind": kind, "config": config, "info": info or {}}
    atomic_save_tensors(tensors, path, metadata={"hoi": json.dumps(meta)})


def read_header(path) -> dict:
    """The checkpoint's JSON metadata (no tensors loaded). Raises InputError naming the file."""
    from safetensors import safe_open

    path = Path(path)
    if not path.is_file():
        raise InputError(f"checkpoint {path}: no such file")
    try:
        with safe_open(str(path), framework="pt") as f:
            raw = (f.metadata() or {}).get("hoi")
    except Exception as e:  # safetensors raises its own error types for corrupt headers
        raise InputError(f"checkpoint {path}: not a readable safetensors file ({e})") from None
    if raw is None:
        raise InputError(f"checkpoint {path}: safetensors file without HOI metadata (not a hoi checkpoint)")
    try:
        meta = json.loads(raw)
    except json.JSONDecodeError as e:
        raise InputError(f"checkpoint {path}: metadata is not valid JSON ({e})") from None
    if meta.get("format") != FORMAT:
        raise InputError(f"checkpoint {path}: format {meta.get('format')!r}, expected {FORMAT!r}")
    if meta.get("version") != VERSION:
        raise InputError(f"checkpoint {path}: version {meta.get('version')!r}, expected {VERSION}")
    return meta


def load_checkpoint(path, kind: str | None = None) -> tuple[dict, dict]:
    """(metadata, tensors). ``kind`` given: a checkpoint of another kind raises InputError."""
    from safetensors.torch import load_file

    meta = read_header(path)
    if kind is not None and meta.get("kind") != kind:
        raise InputError(
            f"checkpoint {path}: is a {meta.get('kind')!r} checkpoint, expected {kind!r}")
    try:
        tensors = load_file(str(path))
    except Exception as e:
        raise InputError(f"checkpoint {path}: tensors unreadable ({e})") from None
    return meta, tensors


def load_init_ae(path, part: str):
    """The P-VQ-VAE of ``part`` from a P-VQ-VAE checkpoint or an SVHO checkpoint (which embeds both):
    the weights ``--init`` fine-tunes from and the autoencoders ``hoi eval ae`` evaluates (here, in
    the models package, so the trainers and the evaluators share it without eval importing train)."""
    from hoi_core.models.pvqvae import PVQVAE

    kind = read_header(path).get("kind")
    if kind == "pvqvae":
        model, meta = PVQVAE.load(path)
        got = meta.get("info", {}).get("part")
        if got not in (None, part):
            raise InputError(f"--init {path}: is an autoencoder of the {got!r} part, not {part!r}")
        return model
    if kind == "svho":
        from hoi_core.models.svho import SVHO
        model = getattr(SVHO.load(path)[0], f"ae_{part}")
        for p in model.parameters():   # SVHO keeps its autoencoders frozen
            p.requires_grad_(True)
        return model
    raise InputError(f"--init {path}: a {kind!r} checkpoint; expected a P-VQ-VAE or SVHO checkpoint")


def split_prefix(tensors: dict, prefix: str) -> dict:
    n = len(prefix)
    return {k[n:]: v for k, v in tensors.items() if k.startswith(prefix)}
