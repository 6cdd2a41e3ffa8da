"""Shared training plumbing: run folders, resumable state (safetensors + JSON, no pickle), progress.

A run folder ``RUN/`` holds::

    model.safetensors        the latest model checkpoint (usable for inference at any time)
    train_state.safetensors  optimizer tensors, the exact training model (``model.*``), torch RNG state; its metadata holds the step, the numpy
                             generator state, the optimizer's JSON fields and the command's arguments
    log.jsonl                one JSON line per logged step

Every file is written to a temporary file in the same folder and moved into place (``os.replace``):
an interrupted run leaves the previous complete checkpoint.
"""
from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import numpy as np

from hoi_core.errors import InputError

MODEL = "model.safetensors"
STATE = "train_state.safetensors"
LOG = "log.jsonl"


#: run folders this process created; :func:`discard_new_runs` removes those a failed run left empty
_NEW_RUNS: list[Path] = []


def prepare_run(out, resume: bool, create: bool = True) -> Path:
    """Check ``out`` for a new run or a ``resume``; create it (``create``; the ranks of a data-parallel
    run other than rank 0 only check, rank 0 writes)."""
    out = Path(out)
    if (out / STATE).exists() and not resume:
        raise InputError(f"--out {out}: holds a training run already; pass --resume to continue it "
                         "or choose another folder")
    if resume and not (out / STATE).exists():
        raise InputError(f"--resume: {out / STATE} not found (nothing to resume)")
    if not create:
        return out
    if not out.exists():
        _NEW_RUNS.append(out)
    out.mkdir(parents=True, exist_ok=True)
    return out


def discard_new_runs() -> list[Path]:
    """Remove the run folders this process created that are still empty — a trainer that failed on its
    data or arguments before its first checkpoint must not leave an empty ``--out`` behind (the CLI
    calls this on an error). Returns the folders removed."""
    gone = []
    while _NEW_RUNS:
        d = _NEW_RUNS.pop()
        try:
            d.rmdir()                      # only an empty folder: anything written stays
            gone.append(d)
        except OSError:
            pass
    return gone


def resolve_device(name: str):
    import torch
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    if name.startswith("cuda") and not torch.cuda.is_available():
        raise InputError(f"--device {name}: CUDA is not available in this torch build")
    return torch.device(name)


def save_train_state(path, step: int, optimizer, rng: np.random.Generator, torch_gen, extra: dict,
                     model=None) -> None:
    """Optimizer, RNGs and (``model``) the exact training model tensors under ``model.*``."""
    import torch
    from hoi_core.models.checkpoint import atomic_save_tensors

    sd = optimizer.state_dict()
    tensors = {"torch_rng": torch_gen.get_state()}
    if model is not None:
        tensors.update({f"model.{k}": v for k, v in model.state_dict().items()})
    plain_state = {}
    for pid, st in sd["state"].items():
        for k, v in st.items():
            if torch.is_tensor(v):
                tensors[f"opt.{pid}.{k}"] = v
            else:
                plain_state.setdefault(str(pid), {})[k] = v
    meta = {"step": int(step), "param_groups": sd["param_groups"], "plain_state": plain_state,
            "numpy_rng": rng.bit_generator.state, "extra": extra}
    atomic_save_tensors(tensors, path, metadata={"hoi_train_state": json.dumps(meta)})


def load_train_state(path, optimizer, rng: np.random.Generator, torch_gen, model=None) -> dict:
    import torch
    from safetensors import safe_open
    from safetensors.torch import load_file

    try:
        with safe_open(str(path), framework="pt") as f:
            meta = json.loads(f.metadata()["hoi_train_state"])
        tensors = load_file(str(path))
    except Exception as e:
        raise InputError(f"{path}: unreadable training state ({e})") from None
    if model is not None:
        sd = {k[6:]: v for k, v in tensors.items() if k.startswith("model.")}
        if sd:
            model.load_state_dict(sd, strict=True)
    state: dict = {}
    for k, v in tensors.items():
        if k.startswith("opt."):
            _, pid, name = k.split(".", 2)
            state.setdefault(int(pid), {})[name] = v
    for pid, st in meta["plain_state"].items():
        state.setdefault(int(pid), {}).update(st)
    optimizer.load_state_dict({"state": state, "param_groups": meta["param_groups"]})
    rng.bit_generator.state = meta["numpy_rng"]
    torch_gen.set_state(tensors["torch_rng"].to(torch.uint8))
    return meta


def generators(run: Path, resume: bool, optimizer, seed: int, model=None):
    """The seeded numpy and torch generators of a run and where its sampling loop stands:
    (rng, gen, step, order, pos) — fresh (``torch.manual_seed`` too), or, with ``resume``, restored with
    the optimizer and the model from ``run``'s training state (so the run continues bit for bit)."""
    import torch
    rng = np.random.default_rng(seed)
    gen = torch.Generator().manual_seed(seed)
    torch.manual_seed(seed)
    step, order, pos = 0, [], 0
    if resume:
        st = load_train_state(Path(run) / STATE, optimizer, rng, gen, model)
        extra = st.get("extra") or {}
        step, order, pos = int(st["step"]), list(extra.get("order", [])), int(extra.get("pos", 0))
    return rng, gen, step, order, pos


def draw(rng: np.random.Generator, order: list, pos: int, n: int, batch: int):
    """The next ``batch`` sample indices of an epoch-wise shuffled order over ``n`` samples (a new
    permutation when the order runs out): (indices, order, pos)."""
    idx = []
    while len(idx) < batch:
        if pos >= len(order):
            order, pos = [int(i) for i in rng.permutation(n)], 0
        idx.append(int(order[pos]))
        pos += 1
    return idx, order, pos


class Progress:
    """One line per ``every`` steps (and the last): step, losses, samples/s, ETA; also log.jsonl.

    A data-parallel run passes ``reduce`` (every rank's accumulated logs → their mean over ranks, a
    collective called by every rank at each logged step) and ``write`` False on all ranks but rank 0;
    ``batch`` is then the global batch."""

    def __init__(self, run: Path, total: int, start: int, batch: int, every: int, quiet: bool = False,
                 reduce=None, write: bool = True):
        self.run, self.total, self.start, self.batch, self.every, self.quiet = run, total, start, batch, every, quiet
        self.reduce, self.write = reduce, write
        self.t0 = time.perf_counter()
        self.acc: dict = {}
        self.n = 0

    def update(self, step: int, logs: dict) -> dict | None:
        for k, v in logs.items():
            self.acc[k] = self.acc.get(k, 0.0) + float(v)
        self.n += 1
        if step % self.every and step != self.total:
            return None
        if self.reduce is not None:
            self.acc = self.reduce(self.acc)
        dt = time.perf_counter() - self.t0
        done = step - self.start
        sps = done * self.batch / max(dt, 1e-9)
        eta = (self.total - step) * self.batch / max(sps, 1e-9)
        rec = {"step": step, **{k: v / self.n for k, v in self.acc.items()},
               "samples_per_s": round(sps, 2), "elapsed_s": round(dt, 1)}
        if not self.write:
            self.acc, self.n = {}, 0
            return rec
        with open(self.run / LOG, "a") as f:
            f.write(json.dumps(rec) + "\n")
        if not self.quiet:
            parts = " ".join(f"{k} {v / self.n:.4f}" for k, v in self.acc.items())
            print(f"step {step}/{self.total}  {parts}  {sps:.1f} samples/s  eta {eta / 60:.1f} min",
                  file=sys.stdout, flush=True)
        self.acc, self.n = {}, 0
        return rec
