"""argparse types shared by the command modules (standard library only: the renderer imports it
inside Blender)."""
from __future__ import annotations

import argparse
import math


def positive_int(text: str) -> int:
    """A count (``--limit``, ``--max-frames``, ``--n``, ``--repeats``, ``--steps``): an integer >= 1.
    A negative value would otherwise act as a Python slice (``ids[:-1]``) and 0 as "no limit"."""
    v = _int(text)
    if v < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {v}")
    return v


def _int(text: str) -> int:
    try:
        return int(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None


def _float(text: str) -> float:
    try:
        v = float(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"must be a finite number, got {text}")
    return v


def non_negative_int(text: str) -> int:
    """A seed or a thread count (``--seed``, ``--threads``): an integer >= 0 (numpy refuses negative seeds)."""
    v = _int(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {v}")
    return v


def positive_float(text: str) -> float:
    """A learning rate (``--lr``): a finite number > 0 (NaN, inf, 0 and negatives are refused)."""
    v = _float(text)
    if not v > 0:
        raise argparse.ArgumentTypeError(f"must be a positive number, got {text}")
    return v


def non_negative_float(text: str) -> float:
    """A noise amplitude (``--jitter``, ``--theta-jitter``): a finite number >= 0."""
    v = _float(text)
    if v < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {text}")
    return v


def probability(text: str) -> float:
    """A probability (``--corrupt-prob``): a finite number in [0, 1]."""
    v = _float(text)
    if not 0.0 <= v <= 1.0:
        raise argparse.ArgumentTypeError(f"must be in [0, 1], got {text}")
    return v


def int_range(lo: int, hi: int, multiple: int = 1):
    """An argparse type for an integer in [lo, hi] (and a multiple of ``multiple``): grid resolutions,
    where 0 divides by zero and a huge value exhausts memory."""
    def check(text: str) -> int:
        v = _int(text)
        if not lo <= v <= hi or v % multiple:
            extra = f", a multiple of {multiple}" if multiple > 1 else ""
            raise argparse.ArgumentTypeError(f"must be an integer in [{lo}, {hi}]{extra}, got {v}")
        return v
    check.__name__ = f"int in [{lo}, {hi}]"
    return check


#: ``--res`` of the remesher (``hoi objects repair``): voxels along the longest side (retried at 1.5x).
REMESH_RES = (16, 256)
#: ``--res`` of decoded output grids (``hoi reconstruct``, ``hoi eval ae|multiview``): multiples of 8.
GRID_RES = (16, 256)
remesh_res = int_range(*REMESH_RES)
grid_res = int_range(*GRID_RES, multiple=8)

#: ``--betas``: shape parameters are in standard deviations; ±3 is the adult range (docs/hand.md).
BETA_MAX = 10.0


def beta(text: str) -> float:
    """One ``--betas`` value: finite, |b| <= BETA_MAX (1e30 used to write a 1e28 m hand)."""
    v = _float(text)
    if abs(v) > BETA_MAX:
        raise argparse.ArgumentTypeError(f"must be within ±{BETA_MAX:g} (standard deviations), got {text}")
    return v


def torch_device(text: str) -> str:
    """``--device`` of the trainers: auto, cpu, cuda or cuda:N (checked before any data is read)."""
    t = text.strip().lower()
    if t in ("auto", "cpu", "cuda"):
        return t
    if t.startswith("cuda:") and t[5:].isdigit():
        return t
    hint = " (the trainers call the GPU 'cuda'; 'gpu' is `hoi render`'s name)" if t == "gpu" else ""
    raise argparse.ArgumentTypeError(f"{text!r}: choose auto, cpu, cuda or cuda:N{hint}")


def parse_shard(text) -> tuple[int, int]:
    """``--shard i/n`` (also a tuple ``(i, n)``) → ``(i, n)`` with 0 <= i < n: this process takes the
    items whose index k has k % n == i. The one shard parser (planner, renderer, banks); raises
    ``ValueError`` with a message naming ``--shard``, which each caller turns into its error type."""
    if isinstance(text, tuple) and len(text) == 2:
        i, n = text
    else:
        try:
            a, b = str(text).split("/")
            i, n = int(a), int(b)
        except ValueError:
            raise ValueError(f"--shard: expected i/n with integers (e.g. 0/4), got {text!r}") from None
    if isinstance(i, bool) or isinstance(n, bool) or not isinstance(i, int) or not isinstance(n, int) \
            or n < 1 or not 0 <= i < n:
        raise ValueError(f"--shard {text if isinstance(text, str) else f'{i}/{n}'}: need 0 <= i < n")
    return i, n


def in_shard(index: int, shard) -> bool:
    """Whether the item with job index ``index`` belongs to ``shard`` (``(i, n)`` from
    :func:`parse_shard`; ``None``: every item): ``index % n == i``. The one selection rule (planner,
    renderer, banks): shards are disjoint and together cover every index."""
    return shard is None or int(index) % shard[1] == shard[0]


class _Renamed(argparse.Action):
    """The old spelling of a renamed option: stores into the new option's ``dest`` and says once, on
    stderr, which name to use (the old one keeps working for scripts written against it)."""

    def __init__(self, option_strings, dest, new: str = "", **kw):
        self.new = new
        super().__init__(option_strings, dest, **kw)

    def __call__(self, parser, namespace, values, option_string=None):
        import sys
        why = (" (--views is reserved for choosing views, e.g. `hoi reconstruct --views 0,2,5`)"
               if option_string == "--views" else "")
        print(f"hoi: warning: {option_string} is deprecated in `{parser.prog}`: use {self.new}{why}",
              file=sys.stderr)
        setattr(namespace, self.dest, values)


def renamed_option(parser, new: str, old: str, **kw) -> None:
    """Add ``new`` with ``kw`` and ``old`` as its deprecated, hidden alias (same ``dest``)."""
    action = parser.add_argument(new, **kw)
    parser.add_argument(old, dest=action.dest, action=_Renamed, new=new, type=kw.get("type"),
                        metavar=kw.get("metavar"), default=argparse.SUPPRESS, help=argparse.SUPPRESS)
