"""The published evaluation protocols, as named settings of :mod:`hoi_core.eval.metrics`.

See /shared/reference/evaluation-protocols.md and docs/metrics.md. Each table a paper prints uses
one protocol; numbers from different protocols are not comparable, so every output names it.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass


@dataclass(frozen=True)
class Protocol:
    name: str
    align: str                      # "gf" | "hand-frame"
    n_samples: int
    hand_thresholds_mm: tuple
    object_thresholds_mm: tuple
    largest_component: bool         # keep only the largest connected component after marching cubes
    grid_res: int                   # marching-cubes resolution the reference uses
    chamfer_unit: str = "cm2"
    notes: str = ""

    def to_dict(self) -> dict:
        return asdict(self)


#: gSDF / AlignSDF / Grasping Field: hand-driven scale+translation ICP applied to hand and object.
GF = Protocol("gf", "gf", 30_000, (1.0, 5.0), (5.0, 10.0), True, 128,
              notes="gSDF/AlignSDF: ICP (scale+translation) of pred hand to GT hand, same transform "
                    "on the object; Chamfer = mean sq. NN GT->pred + pred->GT in cm^2.")
#: iHOI / DDF-HO: object in the hand frame, no alignment. (The reference samples 24,000 points and
#: reports CD in m²; we report the same quantity in cm², named so.)
IHOI = Protocol("ihoi", "hand-frame", 30_000, (1.0, 5.0), (5.0, 10.0), False, 64,
                notes="iHOI/DDF-HO: no alignment, meshes compared in the hand frame; F@5mm, F@10mm.")

PROTOCOLS = {"gf": GF, "ihoi": IHOI, "hand-frame": IHOI}


def get(name: str) -> Protocol:
    try:
        return PROTOCOLS[name]
    except KeyError:
        raise ValueError(f"unknown protocol {name!r}; known: {sorted(PROTOCOLS)}") from None


def for_alignment(align: str) -> Protocol:
    """The protocol a --align choice corresponds to."""
    return GF if align == "gf" else IHOI
