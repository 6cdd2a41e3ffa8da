"""Real hand-object datasets in their published layouts — DexYCB, HO-3D v3, ObMan — presented like
our renders (docs/real-datasets.md).

::

    from hoi_core.data.real import open_loader, import_dataset
    loader = open_loader("dexycb", "/data/dexycb", split="test", select="svho", mano="MANO_RIGHT.pkl")
    for fr in loader.frames(limit=10):          # RealFrame: views (rgb, mask, depth, K, cTw), joints,
        fr.views[0].K, fr.wTh, fr.wTo           #   wTh, wTo, object mesh, hand mesh (with MANO)
    loader.skipped                              # {reason: count} of the frames left out
    import_dataset(loader, "out/dexycb_s0_test")  # our layout: `hoi dataset check`, `hoi eval`, training

A dataset argument ``KIND:PATH[?key=value&...]`` (``dexycb:/data/dexycb?select=svho&mano=M.pkl``) names
one of these; :func:`resolve_dataset` imports it once into a cache folder (``$HOI_CACHE_DIR``, else
``$XDG_CACHE_HOME/hoi``, else ``~/.cache/hoi``) and returns that folder, so every consumer of our
layout (``hoi eval multiview``, the oracle-2D ablation, training readers) runs on it unchanged.

Each loader is a :class:`~hoi_core.data.real.common.RealLoader`: ``candidates()`` lists frame keys
in the split's order, ``load(key)`` gives a :class:`~hoi_core.data.real.common.RealFrame` or skips
it with a reason, ``frames(limit)`` iterates and counts, ``describe()`` and ``absent()`` say what it
read and what our layout will lack.
"""
from __future__ import annotations

import hashlib
import json
import os
import re
from pathlib import Path

from hoi_core.errors import InputError

KINDS = ("dexycb", "ho3d", "obman")
DEFAULT_SPLIT = {"dexycb": "test", "ho3d": "train", "obman": "test"}
OPTION_KEYS = ("mano", "models", "select", "partial", "per_object", "seed")
IMPORT_VERSION = 1          # bump when the conversion changes, so cached imports are redone
_SPEC = re.compile(r"^(dexycb|ho3d|obman):(.+)$", re.IGNORECASE | re.DOTALL)


def loader_class(kind: str):
    k = kind.lower()
    if k == "dexycb":
        from hoi_core.data.real.dexycb import DexYCB
        return DexYCB
    if k == "ho3d":
        from hoi_core.data.real.ho3d import HO3D
        return HO3D
    if k == "obman":
        from hoi_core.data.real.obman import ObMan
        return ObMan
    raise InputError(f"unknown dataset kind {kind!r}: choose {', '.join(KINDS)}")


def is_spec(dataset) -> bool:
    return isinstance(dataset, str) and bool(_SPEC.match(dataset.strip()))


def parse_spec(spec: str) -> tuple[str, str, dict]:
    """``KIND:PATH[?k=v&k=v]`` → (kind, path, options). Options: mano, models, select, partial,
    per_object, seed."""
    m = _SPEC.match(str(spec).strip())
    if not m:
        raise InputError(f"{spec!r}: expected KIND:PATH with KIND one of {', '.join(KINDS)} (e.g. dexycb:/data/dexycb)")
    kind, rest = m.group(1).lower(), m.group(2)
    opts: dict = {}
    path, q, query = rest.rpartition("?")
    if q and query and all("=" in kv for kv in query.split("&")):
        for kv in query.split("&"):
            k, _, v = kv.partition("=")
            k = k.strip().replace("-", "_")
            if k not in OPTION_KEYS:
                raise InputError(f"{spec!r}: unknown option {k!r} (options: {', '.join(OPTION_KEYS)})")
            opts[k] = v.strip()
    else:
        path = rest
    if not path:
        raise InputError(f"{spec!r}: no dataset folder after '{kind}:'")
    return kind, path, opts


def open_loader(kind: str, root, split: str | None = None, **options):
    """The loader of ``kind`` on ``root`` for ``split`` (the kind's default when None)."""
    cls = loader_class(kind)
    opts = {k: v for k, v in options.items() if v is not None}
    return cls(root, split or DEFAULT_SPLIT[kind.lower()], **opts)


def import_dataset(loader, out, limit=None, overwrite=False, progress=True) -> dict:
    from hoi_core.data.real.convert import import_dataset as _imp
    return _imp(loader, out, limit=limit, overwrite=overwrite, progress=progress)


def cache_root() -> Path:
    if os.environ.get("HOI_CACHE_DIR"):
        return Path(os.environ["HOI_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "hoi"


def _file_id(p) -> list:
    p = Path(p).expanduser()
    try:
        st = p.stat()
        return [str(p.resolve()), st.st_size, int(st.st_mtime)]
    except OSError:
        return [str(p), None, None]


def import_dir(kind: str, path, split: str, limit: int | None, opts: dict) -> Path:
    """The cache folder of one import (:func:`cache_root`/real/<kind>-<split>-<hash of the source, the
    split, the limit, the importer version and the options>)."""
    key = {"kind": kind, "root": str(Path(path).expanduser().resolve()), "split": split, "limit": limit,
           "version": IMPORT_VERSION,
           "options": {k: (_file_id(v) if k in ("mano", "models") else v) for k, v in sorted(opts.items())}}
    h = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]
    return cache_root() / "real" / f"{kind}-{re.sub(r'[^A-Za-z0-9_.-]', '_', split)}-{h}"


def resolve_dataset(dataset, split: str | None, limit: int | None = None, quiet: bool = False):
    """``(folder, split)`` to read with our layout's readers.

    A plain folder comes back unchanged. A ``KIND:PATH[?options]`` spec is imported once into a cache
    folder (keyed by the source, split, options, MANO file and ``limit``; reused afterwards) and that
    folder is returned with the split name its index uses. Importing rather than reading the source
    directly keeps one conversion, checked by ``hoi dataset check``, behind every evaluator and trainer
    that reads frames from disk."""
    if not isinstance(dataset, str) or not is_spec(dataset) or Path(dataset).is_dir():
        return dataset, split
    kind, path, opts = parse_spec(dataset)
    if split is None:
        cls = loader_class(kind)
        raise InputError(f"--dataset {dataset}: a {kind} dataset is imported one split at a time: give --split "
                         f"({', '.join(cls.splits[:3])}{', ...' if len(cls.splits) > 3 else ''})")
    out = import_dir(kind, path, split, limit, opts)
    info_path = out / "dataset.json"
    if info_path.is_file() and (out / "index.jsonl").is_file():
        from hoi_core.data.format import read_json

        try:
            info = read_json(info_path, "a cached import's dataset.json", want_object=True)
            cached_split = info["source"]["split"]
        except (InputError, KeyError, TypeError):
            raise InputError(f"{info_path}: an unreadable cached import; delete {out} to import again") from None
        if not quiet:
            print(f"{dataset}: using the import in {out} ({info['source'].get('frames')} frames; delete it to "
                  "import again)", flush=True)
        return out, cached_split
    loader = open_loader(kind, path, split, **opts)
    if not quiet:
        print(f"{dataset}: importing split {split} into {out} (once; later runs reuse it)", flush=True)
    s = import_dataset(loader, out, limit=limit, overwrite=True, progress=not quiet)
    if not quiet:
        print(summary_text(s), flush=True)
    return out, loader.split


def summary_text(s: dict) -> str:
    lines = [f"{s['out']}: {s['frames']} frame(s), {s['views']} view(s) of {s['kind']} {s['split']} in our layout "
             f"({s['seconds']:.1f} s)"]
    for reason, n in s["skipped"].items():
        lines.append(f"  skipped {n} × {reason}")
    for a in s["absent"]:
        lines.append(f"  absent: {a}")
    return "\n".join(lines)
