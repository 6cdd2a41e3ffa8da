"""The shipped model weights (safetensors); a package so the files install with the wheel.

``path(name)`` gives the file of a shipped model: ``svho`` (svho_cpu.safetensors), ``segmenter``,
``keypoints`` (the 2D networks of the image-only reconstruction), ``resolver`` (the hull resolver) and
``ihoi`` (the iHOI object-SDF network, docs/ihoi.md) and ``ghop`` (the G-HOP interaction prior, docs/ghop.md).
"""
from __future__ import annotations

from pathlib import Path

from hoi_core.errors import InputError

HERE = Path(__file__).resolve().parent
FILES = {"svho": "svho_cpu.safetensors", "segmenter": "segmenter_cpu.safetensors",
         "keypoints": "keypoints_cpu.safetensors", "resolver": "resolver_cpu.safetensors",
         "ihoi": "ihoi_cpu.safetensors", "ghop": "ghop_cpu.safetensors"}


def path(name: str) -> Path:
    """The shipped checkpoint ``name``; InputError when this install does not have it."""
    if name not in FILES:
        raise InputError(f"no shipped model {name!r} (known: {', '.join(FILES)})")
    p = HERE / FILES[name]
    if not p.is_file():
        raise InputError(f"the shipped {name} model {p} is missing from this install; pass a checkpoint "
                         f"explicitly (see docs/estimate.md for how it is trained)")
    return p
