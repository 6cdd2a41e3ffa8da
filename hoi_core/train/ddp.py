"""Data-parallel training with torch DDP (``torchrun ... -m hoi_core train ae|svho|ihoi ... --ddp``).

One process per worker (torchrun starts them and sets ``RANK``, ``WORLD_SIZE``, ``LOCAL_RANK``,
``MASTER_ADDR``, ``MASTER_PORT``); the backend follows the device: NCCL on CUDA (process ``LOCAL_RANK``
uses ``cuda:LOCAL_RANK``), Gloo on the CPU.

How a step is split, so that a run of N processes equals a one-process run with the same ``--batch``
(up to float rounding: sums over the batch run in another order):

* ``--batch`` is the **global** batch; it must be divisible by the number of processes.
* **Data preparation is replicated**: every rank draws the same global batch indices (``common.draw``)
  from the same seeded generators and prepares the whole batch with the same augmentation draws, so
  the numpy and torch generators of all ranks stay identical, and ``--resume`` (every rank loads the
  same ``train_state.safetensors``) continues bit for bit. Then each rank keeps its own contiguous
  block of the batch (rank r: items ``[r·B/N, (r+1)·B/N)``) — **the model compute is sharded**. The
  price: reading and augmenting the batch is not sped up by more processes (only the forward and
  backward passes are), in exchange for exactness and an exact resume.
* DDP averages the gradients over ranks; with equal blocks and per-block mean losses this is the
  gradient of the whole batch's mean loss. A loss that is a *weighted* mean (weighted cross-entropy,
  a mean over a varying number of valid views) is rescaled with :meth:`Context.share` so that the
  average over ranks equals the whole batch's weighted mean.
* BatchNorm layers use whole-batch statistics (torch's ``SyncBatchNorm`` on CUDA, :class:`GlobalBatchNorm`
  on the CPU, where torch's does not run), so the forward pass also matches the one-process run.
* Model state changed outside autograd (the P-VQ-VAE codebook usage counts and dead-code restarts)
  is computed from all-gathered data on every rank (``hoi_core.train.ae``); at every checkpoint
  :meth:`Context.divergence` checks that all ranks hold the same model and the checkpoint records it.

Only rank 0 writes ``model.safetensors``, ``train_state.safetensors`` and ``log.jsonl`` and prints;
the checkpoints hold the plain model (not the DDP wrapper), so the usual loaders read them. The logged
losses are the means over ranks (:meth:`Context.mean`).

Without ``--ddp`` the trainers get a no-op :class:`Context` (one process, world 1) and run exactly
the code they ran before.
"""
from __future__ import annotations

import inspect
import os

import torch
import torch.distributed as dist
import torch.nn as nn
from torch.nn.modules.batchnorm import _BatchNorm
from torch.nn.parallel import DistributedDataParallel

from hoi_core.errors import InputError

ENV = ("RANK", "WORLD_SIZE", "LOCAL_RANK", "MASTER_ADDR", "MASTER_PORT")
#: the trainers that support ``--ddp``
SUPPORTED = ("ae", "svho", "ihoi")

LAUNCH_HINT = "torchrun --nproc_per_node N -m hoi_core train ... --ddp"


class Context:
    """Where this process stands in a data-parallel run; a no-op one (``distributed`` False) for a
    plain single-process run, so the trainers have one code path."""

    def __init__(self, device, rank: int = 0, world: int = 1, local_rank: int = 0, backend: str | None = None,
                 owns_group: bool = False):
        self.device, self.rank, self.world, self.local_rank = device, rank, world, local_rank
        self.backend = backend
        self._owns_group = owns_group
        self._bn_group = None

    # -- who am I ----------------------------------------------------------------------------------
    @property
    def distributed(self) -> bool:
        return self.backend is not None

    @property
    def is_main(self) -> bool:
        return self.rank == 0

    # -- sharding ----------------------------------------------------------------------------------
    def bounds(self, n: int) -> tuple[int, int]:
        """This rank's contiguous block [lo, hi) of a global batch of ``n`` items."""
        if n % self.world:
            raise InputError(f"a batch of {n} does not split over {self.world} processes")
        b = n // self.world
        return self.rank * b, (self.rank + 1) * b

    def shard(self, batch_items):
        """This rank's slice of a global batch (a list, numpy array or tensor, first axis); the
        object itself when not distributed."""
        if self.world == 1:
            return batch_items
        lo, hi = self.bounds(len(batch_items))
        return batch_items[lo:hi]

    # -- model -------------------------------------------------------------------------------------
    def wrap(self, model, method: str | None = None, unused: bool = False):
        """The callable a trainer runs its forward through: ``model`` (or ``model.<method>``) when not
        distributed, else a DistributedDataParallel wrapper around it (``method``: the model method to
        call as the forward, e.g. ``"loss"``; ``unused``: some parameters get no gradient in a step).
        BatchNorm layers are switched to whole-batch statistics first (same parameters and buffers, so
        the state dict and the optimizer are unchanged). Call it after the training state is loaded."""
        if not self.distributed:
            return model if method is None else getattr(model, method)
        self._sync_batchnorm(model)
        target = model if method is None else _Method(model, method)
        kw: dict = {"find_unused_parameters": bool(unused)}
        if self.device.type == "cuda":
            kw.update(device_ids=[self.device.index], output_device=self.device.index)
        # every buffer that changes in training is kept equal on all ranks by construction (BatchNorm
        # statistics of the whole batch, the codebook usage all-reduced); no per-forward broadcast
        if "forward_sync_buffers" in inspect.signature(DistributedDataParallel.__init__).parameters:
            kw["forward_sync_buffers"] = False
        else:
            kw["broadcast_buffers"] = False
        return DistributedDataParallel(target, **kw)

    def _sync_batchnorm(self, model) -> None:
        if not any(isinstance(m, _BatchNorm) and not isinstance(m, (nn.SyncBatchNorm, GlobalBatchNorm))
                   for m in model.modules()):
            return
        if self.device.type == "cuda":
            _replace_batchnorm(model, nn.SyncBatchNorm.convert_sync_batchnorm)
            return
        if self._bn_group is None:      # its own group: the statistics never queue behind gradient buckets
            self._bn_group = dist.new_group(backend=self.backend)
        group = self._bn_group
        _replace_batchnorm(model, lambda bn: GlobalBatchNorm.from_batchnorm(bn, group))

    # -- collectives -------------------------------------------------------------------------------
    def _coll(self, t):
        return t.to(self.device) if self.backend == "nccl" else t

    def all_sum(self, tensor):
        """Sum ``tensor`` over ranks, in place (no-op when not distributed); returns it."""
        if self.distributed:
            t = self._coll(tensor)
            dist.all_reduce(t)
            if t is not tensor:
                tensor.copy_(t)
        return tensor

    def gather(self, tensor):
        """All ranks' ``tensor`` (equal shapes) concatenated along the first axis in rank order — the
        whole batch's rows when each rank holds its block; ``tensor`` itself when not distributed."""
        if not self.distributed:
            return tensor
        t = self._coll(tensor.contiguous())
        parts = [torch.empty_like(t) for _ in range(self.world)]
        dist.all_gather(parts, t)
        return torch.cat(parts).to(tensor.device)

    def mean(self, logs: dict) -> dict:
        """The mean over ranks of every (numeric) value of ``logs``; ``logs`` itself when not distributed."""
        if not self.distributed or not logs:
            return logs
        keys = sorted(logs)
        t = torch.tensor([float(logs[k]) for k in keys], dtype=torch.float64)
        self.all_sum(t)
        means = dict(zip(keys, (t / self.world).tolist()))
        return {k: means[k] for k in logs}

    def share(self, local_weight) -> float:
        """``local_weight · world / Σ_ranks local_weight``: the factor by which a rank's weighted-mean loss
        (Σ w·l / Σ w over its block) is multiplied so that the DDP average over ranks is the whole
        batch's weighted mean (Σ w·l / Σ w over all blocks). 1.0 when not distributed."""
        if not self.distributed:
            return 1.0
        w = float(local_weight)
        t = torch.tensor([w], dtype=torch.float64)
        self.all_sum(t)
        total = float(t[0])
        return w * self.world / total if total > 0 else 1.0

    def barrier(self) -> None:
        if self.distributed:
            if self.backend == "nccl":
                dist.barrier(device_ids=[self.device.index])
            else:
                dist.barrier()

    def divergence(self, model) -> float:
        """The largest absolute difference between any rank's parameters and buffers and rank 0's
        (0.0 when the ranks are in sync, as they must be; 0.0 when not distributed)."""
        if not self.distributed:
            return 0.0
        flat = torch.cat([v.detach().reshape(-1).to("cpu", torch.float64) for v in model.state_dict().values()])
        ref = self._coll(flat.clone())
        dist.broadcast(ref, 0)
        d = torch.tensor([float((flat - ref.cpu()).abs().max()) if flat.numel() else 0.0], dtype=torch.float64)
        d = self._coll(d)
        dist.all_reduce(d, op=dist.ReduceOp.MAX)
        return float(d.cpu()[0])

    def checkpoint_info(self, model) -> dict:
        """Extra checkpoint info of a distributed run ({} otherwise): the world size and the measured
        rank divergence. Raises when the ranks have drifted apart (a bug, never expected)."""
        if not self.distributed:
            return {}
        d = self.divergence(model)
        if d > 0.0:
            raise RuntimeError(f"ddp: the {self.world} processes hold different models (max difference {d:g})")
        return {"ddp": {"world": self.world, "backend": self.backend, "rank_divergence": d}}

    def on_main(self, fn, *args, **kwargs) -> None:
        """Run ``fn`` on rank 0 only (checkpoint writing); the other ranks wait for it at a barrier."""
        if self.is_main:
            fn(*args, **kwargs)
        self.barrier()

    def close(self) -> None:
        """End of the run: wait for every rank, then tear the process group down (when this context
        created it)."""
        if self._owns_group:
            if dist.is_initialized():
                try:
                    self.barrier()
                finally:
                    dist.destroy_process_group()
            self._owns_group = False

    def __enter__(self):
        return self

    def __exit__(self, exc_type, exc, tb):
        if exc_type is None:
            self.close()
        elif self._owns_group:
            # an error on this rank: no barrier (the others may never reach it); torchrun stops them
            if dist.is_initialized():
                dist.destroy_process_group()
            self._owns_group = False
        return False


def setup(ddp: bool, device: str, batch: int, quiet: bool = False) -> Context:
    """The context of a run: a no-op one without ``ddp``, else this process's place in the torchrun job
    (the process group is initialised here; rank 0 prints one line about it unless ``quiet``). Clear
    errors for a missing torchrun environment, a ``batch`` that does not split over the processes, or
    GPUs that are not there."""
    from hoi_core.train import common

    if not ddp:
        return Context(common.resolve_device(device))
    missing = [k for k in ENV if not os.environ.get(k)]
    if missing:
        raise InputError(f"--ddp: {', '.join(missing)} not set — this process was not started by torchrun; "
                         f"launch it with `{LAUNCH_HINT}` (or drop --ddp for a single process)")
    try:
        rank, world, local_rank = (int(os.environ[k]) for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"))
    except ValueError:
        raise InputError("--ddp: RANK, WORLD_SIZE and LOCAL_RANK must be integers (set by torchrun)") from None
    if world < 1 or not 0 <= rank < world or local_rank < 0:
        raise InputError(f"--ddp: RANK {rank}, WORLD_SIZE {world}, LOCAL_RANK {local_rank} are inconsistent")
    if batch % world:
        lo = batch - batch % world
        raise InputError(f"--batch {batch}: with --ddp it is the global batch and must be divisible by the "
                         f"{world} processes (e.g. --batch {lo or world} or {lo + world})")
    if not dist.is_available():
        raise InputError("--ddp: this torch build has no torch.distributed")
    if device == "auto":
        use_cuda = torch.cuda.is_available()
    elif device == "cpu":
        use_cuda = False
    elif device.startswith("cuda"):
        if device != "cuda":
            raise InputError(f"--device {device}: with --ddp each process uses cuda:LOCAL_RANK; pass --device cuda")
        if not torch.cuda.is_available():
            raise InputError(f"--device {device}: CUDA is not available in this torch build")
        use_cuda = True
    else:
        raise InputError(f"--device {device!r}: with --ddp choose auto, cpu or cuda")
    if use_cuda:
        n_gpu = torch.cuda.device_count()
        if local_rank >= n_gpu:
            raise InputError(f"--ddp: LOCAL_RANK {local_rank} but only {n_gpu} GPU(s) visible on this node; "
                             "start at most that many processes per node (--nproc_per_node)")
        dev = torch.device("cuda", local_rank)
        torch.cuda.set_device(dev)
        backend = "nccl"
    else:
        dev = torch.device("cpu")
        backend = "gloo"
    owns = False
    if dist.is_initialized():     # a caller that set up its own group (must match torchrun's env)
        if dist.get_world_size() != world or dist.get_rank() != rank:
            raise InputError("--ddp: a process group of another size is already initialised in this process")
        backend = dist.get_backend()
    else:
        dist.init_process_group(backend=backend, init_method="env://")
        owns = True
    if rank == 0 and not quiet:
        print(f"ddp: {world} processes ({backend}, {dev.type}); global batch {batch}, {batch // world} per process",
              flush=True)
    return Context(dev, rank=rank, world=world, local_rank=local_rank, backend=backend, owns_group=owns)


# ------------------------------------------------------------------------------------------------
# helpers

class _Method(nn.Module):
    """``model.<name>(...)`` as a module's forward, so that DDP sees the call (e.g. a model's ``loss``)."""

    def __init__(self, model, name: str):
        super().__init__()
        self.model = model
        self.name = name

    def forward(self, *args, **kwargs):
        return getattr(self.model, self.name)(*args, **kwargs)


def _replace_batchnorm(module, convert) -> None:
    """Replace every plain BatchNorm child of ``module`` (recursively) by ``convert(child)``."""
    for name, child in module.named_children():
        if isinstance(child, _BatchNorm) and not isinstance(child, (nn.SyncBatchNorm, GlobalBatchNorm)):
            setattr(module, name, convert(child))
        else:
            _replace_batchnorm(child, convert)


class _AllReduceSum(torch.autograd.Function):
    """Sum over the ranks of ``group`` with a gradient (that of a sum over ranks: the sum of the
    ranks' gradients)."""

    @staticmethod
    def forward(ctx, t, group):
        ctx.group = group
        t = t.clone(memory_format=torch.contiguous_format)
        dist.all_reduce(t, group=group)
        return t

    @staticmethod
    def backward(ctx, grad):
        grad = grad.clone(memory_format=torch.contiguous_format)
        dist.all_reduce(grad, group=ctx.group)
        return grad, None


class GlobalBatchNorm(_BatchNorm):
    """BatchNorm whose training statistics are those of the whole batch over all ranks (the CPU
    counterpart of ``torch.nn.SyncBatchNorm``, which runs on GPUs only): every rank's count, mean and
    sum of squared deviations are exchanged (one all-reduce, with a gradient) and combined exactly.
    Same parameters and buffers as the BatchNorm it replaces; in eval mode, or without a process
    group of several ranks, it is that BatchNorm."""

    group = None

    def __getstate__(self):
        # copies (the checkpoint snapshot) drop the process group, which cannot be copied; a copy
        # that trains again would use the default group
        state = dict(self.__dict__)
        state.pop("group", None)
        return state

    def _check_input_dim(self, input):
        if input.dim() < 2:
            raise ValueError(f"expected at least 2D input (got {input.dim()}D input)")

    @classmethod
    def from_batchnorm(cls, bn, group) -> "GlobalBatchNorm":
        new = cls(bn.num_features, bn.eps, bn.momentum, bn.affine, bn.track_running_stats)
        if bn.affine:
            new.weight, new.bias = bn.weight, bn.bias
        if bn.track_running_stats:
            new.running_mean, new.running_var = bn.running_mean, bn.running_var
            new.num_batches_tracked = bn.num_batches_tracked
        new.train(bn.training)
        new.group = group
        return new

    def forward(self, x):
        if not (self.training and dist.is_initialized() and dist.get_world_size(self.group) > 1):
            return super().forward(x)
        self._check_input_dim(x)
        W, r = dist.get_world_size(self.group), dist.get_rank(self.group)
        C = x.shape[1]
        dims = [0] + list(range(2, x.dim()))
        shape = [1, C] + [1] * (x.dim() - 2)
        mean_l = x.mean(dims)
        m2_l = ((x - mean_l.view(shape)) ** 2).sum(dims)
        row = torch.cat([x.new_full((1,), float(x.numel() // C)), mean_l, m2_l])
        packed = torch.zeros(W, 2 * C + 1, dtype=x.dtype, device=x.device)
        packed = packed.index_copy(0, torch.tensor([r], device=x.device), row[None])
        rows = _AllReduceSum.apply(packed, self.group)           # every rank's row
        counts, means, m2s = rows[:, :1], rows[:, 1:C + 1], rows[:, C + 1:]
        N = counts.sum()
        mean = (counts * means).sum(0) / N
        m2 = (m2s + counts * (means - mean) ** 2).sum(0)         # Chan et al.'s pairwise combination
        y = (x - mean.view(shape)) * torch.rsqrt((m2 / N).view(shape) + self.eps)
        if self.affine:
            y = y * self.weight.view(shape) + self.bias.view(shape)
        if self.track_running_stats:
            with torch.no_grad():
                self.num_batches_tracked.add_(1)
                f = (1.0 / float(self.num_batches_tracked)) if self.momentum is None else self.momentum
                self.running_mean.mul_(1 - f).add_(mean.detach() * f)
                self.running_var.mul_(1 - f).add_(m2.detach() / max(float(N) - 1.0, 1.0) * f)
        return y
