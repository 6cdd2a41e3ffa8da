"""Job robustness: shards, resume after SIGKILL, failing frames, determinism (real bpy renders)."""
from __future__ import annotations

import filecmp
import json
import os
import signal
import subprocess
import sys
import time

import pytest

import render_scenes as scenes
from render_jobs import job

REPO = os.path.dirname(os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
KW = dict(width=48, height=48, n_views=3, samples=2)


def _cmd(root, *extra):
    return [sys.executable, "-m", "render_jobs", str(root), "--no-progress", "--threads", "1", *extra]


def _files(root):
    out = {}
    for d, _dirs, files in os.walk(os.path.join(root, "frames")):
        for f in files:
            p = os.path.join(d, f)
            out[os.path.relpath(p, root)] = p
    return out


def _index_ids(root):
    with open(os.path.join(root, "index.jsonl")) as f:
        return [json.loads(line)["id"] for line in f if line.strip()]


def _same_dataset(a, b):
    fa, fb = _files(a), _files(b)
    assert sorted(fa) == sorted(fb)
    diff = [k for k in fa if not filecmp.cmp(fa[k], fb[k], shallow=False)]
    assert diff == [], diff[:5]


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    root = tmp_path_factory.mktemp("ref")
    scenes.write_job(root, 4, **KW)
    assert job.render_job(str(root), progress=False, threads=1)["rendered"] == 4
    return root


def test_shards_are_disjoint_and_together_equal_one_run(reference, tmp_path):
    scenes.write_job(tmp_path, 4, **KW)
    procs = [subprocess.Popen(_cmd(tmp_path, "--shard", f"{i}/2"), cwd=REPO, stdout=subprocess.PIPE,
                              stderr=subprocess.PIPE, text=True) for i in range(2)]
    outs = [p.communicate(timeout=120) for p in procs]
    for p, (out, err) in zip(procs, outs):
        assert p.returncode == 0, err[-2000:]
        assert json.loads(out.strip().splitlines()[-1])["rendered"] == 2
    ids = _index_ids(tmp_path)
    assert sorted(ids) == ["000000", "000001", "000002", "000003"]
    _same_dataset(reference, tmp_path)  # same seed, same dataset (Cycles seed included)


def test_killed_job_resumes_without_lost_or_duplicated_frames(reference, tmp_path):
    scenes.write_job(tmp_path, 4, **KW)
    p = subprocess.Popen(_cmd(tmp_path), cwd=REPO, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    index = os.path.join(tmp_path, "index.jsonl")
    deadline = time.time() + 90
    while time.time() < deadline and p.poll() is None:
        if os.path.exists(index) and os.path.getsize(index) > 0:
            break
        time.sleep(0.02)
    os.kill(p.pid, signal.SIGKILL)
    p.wait()
    done = _index_ids(tmp_path)
    assert 1 <= len(done) < 4, "kill must land mid-job"
    # only complete frames are listed; partial work stays in a temp folder
    for fid in done:
        assert os.path.isdir(os.path.join(tmp_path, "frames", fid))
    r = subprocess.run(_cmd(tmp_path), cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads(r.stdout.strip().splitlines()[-1])
    assert summary["skipped"] >= len(done) and summary["rendered"] + summary["skipped"] == 4
    ids = _index_ids(tmp_path)
    assert sorted(set(ids)) == ["000000", "000001", "000002", "000003"] and len(ids) == 4
    assert not [d for d in os.listdir(os.path.join(tmp_path, "frames")) if d.startswith(".tmp-")]
    _same_dataset(reference, tmp_path)


def test_stale_temp_folder_is_cleaned_and_frame_rendered(tmp_path):
    scenes.write_job(tmp_path, 1, **KW)
    stale = tmp_path / "frames" / ".tmp-000000"
    (stale / "views" / "00").mkdir(parents=True)
    (stale / "views" / "00" / "rgb.png").write_bytes(b"half")
    assert job.render_job(str(tmp_path), progress=False)["rendered"] == 1
    assert not stale.exists()
    assert (tmp_path / "frames" / "000000" / "views" / "02" / "rgb.png").stat().st_size > 100


def test_frame_in_folder_but_not_in_index_is_recovered(reference, tmp_path):
    import shutil

    scenes.write_job(tmp_path, 2, **KW)
    (tmp_path / "frames").mkdir()
    shutil.copytree(reference / "frames" / "000001", tmp_path / "frames" / "000001")
    s = job.render_job(str(tmp_path), progress=False)
    assert s == {"rendered": 1, "failed": 0, "skipped": 1, "total": 2}
    assert sorted(_index_ids(tmp_path)) == ["000000", "000001"]


def test_failing_frame_is_logged_and_the_job_goes_on(tmp_path):
    scenes.write_job(tmp_path, 3, bad=("000001",), **KW)
    r = subprocess.run(_cmd(tmp_path), cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 1  # some frames failed
    assert json.loads(r.stdout.strip().splitlines()[-1]) == {"rendered": 2, "failed": 1, "skipped": 0, "total": 3}
    assert sorted(_index_ids(tmp_path)) == ["000000", "000002"]
    errs = [json.loads(line) for line in open(tmp_path / "errors.jsonl")]
    assert [e["id"] for e in errs] == ["000001"] and errs[0]["error"] and "Traceback" in errs[0]["traceback"]
    assert not (tmp_path / "frames" / "000001").exists()
    assert not (tmp_path / "frames" / ".tmp-000001").exists()


def test_run_py_entry_renders_like_python_m(reference, tmp_path):
    """blender -b -P render_jobs/run.py -- DIR: same code path, run here through the bpy module."""
    scenes.write_job(tmp_path, 4, **KW)
    run_py = os.path.join(REPO, "render_jobs", "run.py")
    code = ("import runpy, sys; sys.argv = ['blender', '-b', '-P', sys.argv[1], '--', sys.argv[2], "
            "'--no-progress', '--threads', '1', '--shard', '1/2']; runpy.run_path(sys.argv[3], run_name='__main__')")
    r = subprocess.run([sys.executable, "-c", code, run_py, str(tmp_path), run_py], cwd=str(tmp_path),
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert sorted(_index_ids(tmp_path)) == ["000001", "000003"]
    for fid in ("000001", "000003"):
        a, b = reference / "frames" / fid, tmp_path / "frames" / fid
        for rel in ("views/00/rgb.png", "views/02/depth.exr", "annotations.json", "meshes/hand.ply"):
            assert filecmp.cmp(a / rel, b / rel, shallow=False), rel


def test_bad_plan_and_shard_are_named_errors(tmp_path):
    r = subprocess.run(_cmd(tmp_path), cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "plan.json" in r.stderr and "not found" in r.stderr
    scenes.write_job(tmp_path, 1, **KW)
    r = subprocess.run(_cmd(tmp_path, "--shard", "2/2"), cwd=REPO, capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "--shard" in r.stderr


def test_frames_option_renders_only_the_named_planned_frames(reference, tmp_path):
    """``--frames`` (what a Ray task runs): only those frames, identical to the full run; an id that
    is not planned, or not a plain folder name, is a named error."""
    scenes.write_job(tmp_path, 4, **KW)
    r = subprocess.run(_cmd(tmp_path, "--frames", "000002,000000"), cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout.strip().splitlines()[-1]) == {"rendered": 2, "failed": 0, "skipped": 0, "total": 2}
    assert sorted(_index_ids(tmp_path)) == ["000000", "000002"]
    for fid in ("000000", "000002"):
        for rel in ("views/01/rgb.png", "views/00/depth.exr", "annotations.json"):
            assert filecmp.cmp(reference / "frames" / fid / rel, tmp_path / "frames" / fid / rel, shallow=False)
    for bad, msg in (("000009", "000009 not planned"), ("../x", "--frames must list frame ids"), (",", "--frames")):
        r = subprocess.run(_cmd(tmp_path, "--frames", bad), cwd=REPO, capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and msg in r.stderr, r.stderr[-1000:]


def test_renders_with_only_bpy_numpy_and_the_standard_library(reference, tmp_path):
    """A stock Blender has no torch/trimesh/scipy/skimage/PIL/OpenEXR/tqdm: block them all."""
    from hoi_core.data import format as fmt
    from hoi_core.scene import spec as S

    scenes.write_job(tmp_path, 2, **KW)
    job.ensure_textures(S.load(tmp_path / "plan" / "000000" / "scene.json"), fmt.textures_dir(tmp_path))
    blocked = ["torch", "trimesh", "scipy", "skimage", "PIL", "OpenEXR", "tqdm", "pytest"]
    code = ("import sys\n"
            f"for m in {blocked!r}: sys.modules[m] = None\n"
            "from render_jobs.job import main\n"
            "rc = main([sys.argv[1], '--threads', '1'])\n"
            f"leaked = [m for m in {blocked!r} if sys.modules.get(m) is not None]\n"
            "assert not leaked, leaked\n"
            "sys.exit(rc)\n")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "frames/s" in r.stderr and "ETA" in r.stderr  # the fallback progress line
    for fid in ("000000", "000001"):
        for rel in ("views/01/rgb.png", "views/01/mask.png", "views/01/normal.exr", "annotations.json"):
            assert filecmp.cmp(reference / "frames" / fid / rel, tmp_path / "frames" / fid / rel, shallow=False)


def test_missing_texture_without_scikit_image_fails_the_frame_with_a_named_file(tmp_path):
    scenes.write_job(tmp_path, 1, **KW)
    code = ("import sys\nsys.modules['skimage'] = None\nfrom render_jobs.job import main\n"
            "sys.exit(main([sys.argv[1], '--no-progress']))\n")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path)], cwd=REPO, capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 1
    err = json.loads((tmp_path / "errors.jsonl").read_text().splitlines()[0])
    assert "brick.png" in err["error"] and "textures" in err["error"]


def test_device_gpu_renders_on_a_gpu_or_fails_early_with_a_clear_error(tmp_path):
    scenes.write_job(tmp_path, 1, **KW)
    r = subprocess.run(_cmd(tmp_path, "--device", "gpu"), cwd=REPO, capture_output=True, text=True, timeout=120)
    if r.returncode == 2:
        assert "found no GPU" in r.stderr and not (tmp_path / "errors.jsonl").exists()
    else:
        assert r.returncode == 0, r.stderr[-2000:]
        assert json.loads((tmp_path / "index.jsonl").read_text())["device"].startswith("GPU:")


def test_unreadable_texture_fails_the_frame_before_rendering_and_is_retried(tmp_path):
    """Field report (issue 17, item 1): the plan's textures/*.png overwritten with 100 random bytes
    rendered magenta and the frames were indexed. Now every frame fails before rendering, is logged
    with the file name, never indexed, and renders once the pictures are good again."""
    import numpy as np

    from hoi_core.data import format as fmt
    from hoi_core.scene import spec as S

    scenes.write_job(tmp_path, 2, world_image=True, **KW)
    tex = fmt.textures_dir(tmp_path)
    job.ensure_textures(S.load(tmp_path / "plan" / "000000" / "scene.json"), tex)
    pngs = sorted(p for p in os.listdir(tex) if p.endswith(".png"))
    assert pngs == ["brick.png", "coffee.png"]
    rng = np.random.default_rng(1)
    for p in pngs:
        with open(os.path.join(tex, p), "wb") as f:
            f.write(rng.bytes(100))
    r = subprocess.run(_cmd(tmp_path), cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stderr[-2000:]
    assert json.loads(r.stdout.strip().splitlines()[-1]) == {"rendered": 0, "failed": 2, "skipped": 0, "total": 2}
    assert not (tmp_path / "index.jsonl").exists() or _index_ids(tmp_path) == []
    errs = [json.loads(line) for line in open(tmp_path / "errors.jsonl")]
    assert [e["id"] for e in errs] == ["000000", "000001"]
    for e in errs:
        assert e["error"].startswith("BuildError: texture 'skimage:brick'") and "brick.png" in e["error"], e["error"]
        assert "cannot read this picture" in e["error"]
        assert "render_view" not in e["traceback"]  # failed while building the scene, before any render
    assert "brick.png" in r.stderr
    assert os.listdir(tmp_path / "frames") == []
    # retried like any failed frame: deleted pictures are re-exported (scikit-image is importable here)
    for p in pngs:
        os.remove(os.path.join(tex, p))
    r = subprocess.run(_cmd(tmp_path), cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr[-2000:]
    assert json.loads(r.stdout.strip().splitlines()[-1]) == {"rendered": 2, "failed": 0, "skipped": 0, "total": 2}
    assert sorted(_index_ids(tmp_path)) == ["000000", "000001"]


def test_load_image_refuses_pictures_blender_cannot_decode(tmp_path):
    """compat.load_image: random bytes, an empty file, a truncated and a bit-flipped PNG all raise
    (bpy makes 0x0 images of them without raising); a good PNG loads. The world picture goes through
    the same check (build.load_texture), naming its file."""
    import numpy as np

    from render_jobs import build, compat, writer

    compat.reset_scene()
    good = tmp_path / "good.png"
    writer.write_png(str(good), np.random.default_rng(0).integers(0, 255, (64, 64, 3)).astype(np.uint8), srgb=True)
    data = good.read_bytes()
    flipped = bytearray(data)
    flipped[len(data) // 2:len(data) // 2 + 40] = b"\0" * 40
    bad = {"random.png": np.random.default_rng(2).bytes(100), "empty.png": b"",
           "truncated.png": data[:len(data) // 2], "flipped.png": bytes(flipped)}
    img = compat.load_image(str(good))
    assert tuple(img.size) == (64, 64) and img.has_data
    for name, b in bad.items():
        (tmp_path / name).write_bytes(b)
        n_images = len(__import__("bpy").data.images)
        with pytest.raises(compat.ImageLoadError, match="cannot read this picture"):
            compat.load_image(str(tmp_path / name))
        assert len(__import__("bpy").data.images) == n_images  # the failed image is not left behind
    (tmp_path / "coffee.png").write_bytes(bad["random.png"])
    with pytest.raises(build.BuildError, match=r"texture 'skimage:coffee': .*coffee\.png: Blender cannot read"):
        build.build_world(__import__("bpy").context.scene,
                          {"color": [0.3, 0.3, 0.3], "strength": 1.0, "image": "skimage:coffee"}, [str(tmp_path)])


def test_non_square_pixels_fail_the_frame_before_rendering(tmp_path):
    """bpy 5.0.1 cannot write the passes' multilayer EXR for a camera with fx != fy (it used to fail
    after the render with 'Error writing render result'): the frame fails while building the scene,
    with a message that names the camera and says what to do."""
    scenes.write_job(tmp_path, 1, fx_scale=1.25, **KW)
    r = subprocess.run(_cmd(tmp_path), cwd=REPO, capture_output=True, text=True, timeout=120)
    assert r.returncode == 1, r.stderr[-2000:]
    assert json.loads(r.stdout.strip().splitlines()[-1])["failed"] == 1
    err = json.loads(open(tmp_path / "errors.jsonl").readline())
    assert err["error"].startswith("BuildError: camera cam00: fx") and "square pixels" in err["error"], err["error"]
    assert "render_view" not in err["traceback"]
