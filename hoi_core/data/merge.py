"""``hoi dataset merge SRC... --out DST``: join copies of one job's folder into one dataset.

For output that is not on a shared file system: each node of a Ray cluster (or each machine running
``hoi render --shard i/n``) writes its own ``DIR``; merging them gives the folder one machine would have
written (docs/scale.md). Every source must hold the same job (``job.toml`` byte for byte) and dataset
format version; a frame found in several sources (or already in DST) must be identical file for file,
else nothing is written and the frame is named. Copied: complete frames (``frames/<id>/`` with their
index line), planned frames (``plan/<id>/``), ``textures/``, grasp-library entries; ``plan.json`` is
rewritten from the frames on disk. Failure logs are not copied: a frame no source completed is rendered
by running the job again on DST (``hoi render JOB --out DST``), which skips everything merged.

Each frame folder is copied to a temporary name in DST and renamed into place, then indexed, so an
interrupted merge leaves whole frames only and a rerun completes it.
"""
from __future__ import annotations

import filecmp
import os
import shutil
from dataclasses import dataclass, field

from hoi_core import atomic
from hoi_core.data import format as fmt
from hoi_core.errors import InputError


class MergeError(InputError):
    """Sources that cannot be merged (different jobs, versions, or conflicting frames)."""


@dataclass
class MergeReport:
    out_dir: str
    frames_added: list = field(default_factory=list)
    frames_present: list = field(default_factory=list)   # already in DST (identical)
    plans_added: int = 0
    textures_added: int = 0
    grasp_entries_added: int = 0
    job_frames: int = 0
    rendered: int = 0                                     # frames in DST now

    def summary(self) -> str:
        return (f"merged {len(self.frames_added)} frame(s) ({len(self.frames_present)} already there), "
                f"{self.plans_added} planned frame(s), {self.textures_added} texture(s), "
                f"{self.grasp_entries_added} grasp-library entr(y/ies) -> {self.out_dir}; "
                f"{self.rendered}/{self.job_frames} frames of the job rendered"
                + (f" (render the rest with `hoi render JOB --out {self.out_dir}`)"
                   if self.rendered < self.job_frames else ""))


def _tree(root: str) -> dict:
    out = {}
    for d, dirs, files in os.walk(root):
        dirs.sort()
        for f in files:
            p = os.path.join(d, f)
            out[os.path.relpath(p, root)] = p
    return out


def same_tree(a: str, b: str) -> bool:
    """Two folders hold the same file names with the same bytes."""
    ta, tb = _tree(a), _tree(b)
    return sorted(ta) == sorted(tb) and all(filecmp.cmp(ta[k], tb[k], shallow=False) for k in ta)


def _read_bytes(path: str) -> bytes | None:
    try:
        with open(path, "rb") as f:
            return f.read()
    except FileNotFoundError:
        return None


def _entries(root: str, sub: str, need: str | None = None) -> list[str]:
    d = os.path.join(root, sub)
    if not os.path.isdir(d):
        return []
    return sorted(n for n in os.listdir(d) if not n.startswith(".") and os.path.isdir(os.path.join(d, n))
                  and (need is None or os.path.isfile(os.path.join(d, n, need))))


def _copy_dir(src: str, dst: str) -> None:
    """Copy the folder ``src`` to ``dst`` (a temporary copy renamed into place; a leftover at ``dst``
    is replaced)."""
    with atomic.atomic_dir(dst, existing="replace", prefix=f".{os.path.basename(dst)}.merge-") as tmp:
        shutil.copytree(src, tmp, dirs_exist_ok=True)


def _index_lines(root: str) -> dict:
    path = os.path.join(root, fmt.INDEX)
    return {e["id"]: e for e in fmt.read_index(path)} if os.path.exists(path) else {}


def merge_datasets(sources, out_dir) -> MergeReport:
    """Merge the job folders ``sources`` into ``out_dir`` (created, or an existing copy of the same job)."""
    from hoi_core.scene.plan import write_plan_doc

    sources = [os.path.abspath(os.fspath(s)) for s in sources]
    out_dir = os.path.abspath(os.fspath(out_dir))
    if not sources:
        raise MergeError("hoi dataset merge: give at least one source folder")
    if out_dir in sources:
        raise MergeError(f"--out {out_dir}: is also a source; merge into a new or another folder")
    job_bytes, version, where = None, None, None
    for s in sources + ([out_dir] if os.path.isdir(out_dir) else []):
        is_dst = s == out_dir
        if not os.path.isdir(s):
            raise MergeError(f"{s}: no such folder")
        jb = _read_bytes(os.path.join(s, "job.toml"))
        if jb is None:
            if is_dst and not os.listdir(s):
                continue
            raise MergeError(f"{os.path.join(s, 'job.toml')}: not found — {s} is not a job folder made by "
                             "`hoi plan` / `hoi render`")
        if job_bytes is None:
            job_bytes, where = jb, s
        elif jb != job_bytes:
            raise MergeError(f"{os.path.join(s, 'job.toml')}: a different job than {os.path.join(where, 'job.toml')}; "
                             "only copies of one job can be merged")
        dj = os.path.join(s, fmt.DATASET_JSON)
        if os.path.exists(dj):
            v = _version(dj)
            if version is None:
                version = v
            elif v != version:
                raise MergeError(f"{dj}: dataset version {v!r}, other sources hold version {version!r}")
    # plan every copy first: conflicts are found before anything is written
    dst_frames = set(_entries(out_dir, fmt.FRAMES))
    dst_plans = set(_entries(out_dir, "plan", "scene.json"))
    frame_src, plan_src, lines = {}, {}, {}
    for s in sources:
        idx = _index_lines(s)
        for fid in _entries(s, fmt.FRAMES):
            p = os.path.join(s, fmt.FRAMES, fid)
            other = frame_src.get(fid) or (os.path.join(out_dir, fmt.FRAMES, fid) if fid in dst_frames else None)
            if other is not None:
                if not same_tree(p, other):
                    raise MergeError(f"frame {fid}: {p} and {other} differ; nothing was merged")
                if fid in frame_src:
                    continue
            frame_src[fid] = p
            lines[fid] = idx.get(fid) or {"id": fid, "recovered": True}
        for fid in _entries(s, "plan", "scene.json"):
            p = os.path.join(s, "plan", fid)
            other = plan_src.get(fid) or (os.path.join(out_dir, "plan", fid) if fid in dst_plans else None)
            if other is not None:
                if not same_tree(p, other):
                    raise MergeError(f"planned frame {fid}: {p} and {other} differ; nothing was merged")
                if fid in plan_src:
                    continue
            plan_src[fid] = p
    os.makedirs(os.path.join(out_dir, fmt.FRAMES), exist_ok=True)
    if _read_bytes(os.path.join(out_dir, "job.toml")) is None:
        atomic.write_bytes(os.path.join(out_dir, "job.toml"), job_bytes)
    if not os.path.exists(os.path.join(out_dir, fmt.DATASET_JSON)):
        for s in sources:
            b = _read_bytes(os.path.join(s, fmt.DATASET_JSON))
            if b is not None:
                atomic.write_bytes(os.path.join(out_dir, fmt.DATASET_JSON), b)
                break
    rep = MergeReport(out_dir=out_dir)
    for sub, counter in (("textures", "textures_added"), ("grasps", "grasp_entries_added")):
        for s in sources:
            d = os.path.join(s, sub)
            if not os.path.isdir(d):
                continue
            for n in sorted(os.listdir(d)):
                p = os.path.join(d, n)
                if n.startswith(".") or not os.path.isfile(p):
                    continue
                q = os.path.join(out_dir, sub, n)
                if os.path.exists(q):
                    if sub == "textures" and not filecmp.cmp(p, q, shallow=False):
                        raise MergeError(f"{p} and {q} differ")
                    continue
                atomic.write_bytes(q, _read_bytes(p), fsync=False)
                setattr(rep, counter, getattr(rep, counter) + 1)
    for fid, p in sorted(plan_src.items()):
        if fid not in dst_plans:
            dst = os.path.join(out_dir, "plan", fid)
            if os.path.isdir(dst):   # a broken leftover (no scene.json)
                shutil.rmtree(dst)
            _copy_dir(p, dst)
            rep.plans_added += 1
    indexed = set(_index_lines(out_dir))
    for fid, p in sorted(frame_src.items()):
        if fid in dst_frames:
            rep.frames_present.append(fid)
        else:
            _copy_dir(p, fmt.frame_dir(out_dir, fid))
            rep.frames_added.append(fid)
        if fid not in indexed:   # new, or an earlier merge stopped between the rename and the line
            atomic.append_line(os.path.join(out_dir, fmt.INDEX), lines[fid])
            indexed.add(fid)
    # plan.json: the union of the copies' plan entries whose frame is now planned in DST
    head, entries = None, {}
    for s in ([out_dir] if os.path.exists(os.path.join(out_dir, fmt.PLAN_JSON)) else []) + sources:
        try:
            doc = fmt.read_plan(s)
        except fmt.PlanError as e:
            raise MergeError(str(e)) from None
        head = head or doc
        for fr in doc["frames"]:
            entries.setdefault(fr["id"], fr)
    planned = set(_entries(out_dir, "plan", "scene.json"))
    write_plan_doc(out_dir, head.get("job"), head.get("seed"), head.get("n_frames"),
                   [fr for fid, fr in entries.items() if fid in planned])
    rep.rendered = len(_entries(out_dir, fmt.FRAMES))
    rep.job_frames = max(int(head.get("n_frames") or 0), rep.rendered)
    return rep


def _version(path: str):
    return fmt.read_json(path, "dataset.json", error=MergeError, want_object=True).get("version")
