"""One shard rule (field report D8): ``--shard i/n`` is parsed by hoi_core.cli.args.parse_shard and
an item belongs to shard (i, n) when its job index k has k % n == i (cli.args.in_shard), for the
planner, the renderer and the banks alike."""
from __future__ import annotations

import pytest

from hoi_core.cli.args import in_shard, parse_shard
from hoi_core.scene.plan import shard_frames


def test_shards_are_disjoint_and_cover_every_index():
    for n in (1, 2, 3, 7):
        shards = [shard_frames(20, parse_shard(f"{i}/{n}")) for i in range(n)]
        assert sorted(k for s in shards for k in s) == list(range(20))
        assert all(k % n == i for i, s in enumerate(shards) for k in s)
    assert shard_frames(5, None) == list(range(5)) and all(in_shard(k, None) for k in range(5))
    assert in_shard("7", (1, 3)) and not in_shard(7, (0, 3))  # a plan.json index may be a string


def test_the_renderer_uses_the_same_rule():
    import ast
    from pathlib import Path

    src = (Path(__file__).resolve().parents[1] / "render_jobs" / "job.py").read_text(encoding="utf-8")
    calls = {n.func.id for n in ast.walk(ast.parse(src)) if isinstance(n, ast.Call) and isinstance(n.func, ast.Name)}
    assert "in_shard" in calls
    with pytest.raises(ValueError, match="--shard"):
        parse_shard("3/3")
