"""Running past one machine: Ray for planning and rendering (``ray_jobs``), merging per-node outputs
(``hoi_core.data.merge``); torch DDP for training lives beside the trainers (``hoi_core.train.ddp``).
See docs/scale.md."""
