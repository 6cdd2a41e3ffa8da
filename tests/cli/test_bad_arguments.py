"""Bad option values and unreadable JSON/TOML inputs are clear one-line errors, exit 2, no traceback
(issue 17, items 6 and 12-16: `--seed -1`, `--lr nan`, `--set K=abc`, `--device tpu`, `--betas 1e30`,
`--res 0`, non-UTF-8 or deeply nested JSON/TOML)."""
from __future__ import annotations

import os

import pytest

from hoi_core.cli.main import main

ZEROS9 = ["0"] * 9


def _refused_by_argparse(argv, capsys):
    """argparse's own exit: SystemExit(2), the last stderr line names the argument."""
    with pytest.raises(SystemExit) as e:
        main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    return err.strip().splitlines()[-1]


@pytest.mark.parametrize("argv, arg, text", [
    # negative seeds (numpy's "expected non-negative integer" traceback, item 13)
    (["hand", "export", "--pose", "random", "--seed", "-5", "--out", "h.glb"], "--seed", "must be >= 0"),
    (["objects", "sample", "--category", "can", "--n", "1", "--seed", "-1", "--out", "o"], "--seed", "must be >= 0"),
    (["grasp", "--category", "can", "--seed", "-3", "--out", "g"], "--seed", "must be >= 0"),
    (["eval", "meshes", "--pred", "p", "--gt", "g", "--seed", "-1"], "--seed", "must be >= 0"),
    (["dataset", "sdf-bank", "--out", "b", "--templates", "t", "--n", "2", "--seed", "-1"], "--seed", ">= 0"),
    (["dataset", "hull-bank", "--out", "b", "--templates", "t", "--n", "2", "--seed", "x"], "--seed",
     "not a whole number"),
    # trainers (item 14)
    (["train", "ae", "--dataset", "d", "--part", "hand", "--out", "o", "--lr", "nan"], "--lr", "finite"),
    (["train", "ae", "--dataset", "d", "--part", "hand", "--out", "o", "--lr", "-1"], "--lr", "positive"),
    (["train", "svho", "--dataset", "d", "--out", "o", "--lr", "inf"], "--lr", "finite"),
    (["train", "resolver", "--bank", "b", "--out", "o", "--lr", "0"], "--lr", "positive"),
    (["train", "segmenter", "--dataset", "d", "--out", "o", "--batch", "0"], "--batch", "at least 1"),
    (["train", "ae", "--dataset", "d", "--part", "hand", "--out", "o", "--device", "tpu"], "--device",
     "choose auto, cpu, cuda or cuda:N"),
    (["train", "keypoints", "--dataset", "d", "--out", "o", "--device", "gpu"], "--device", "'cuda'"),
    (["train", "resolver", "--bank", "b", "--out", "o", "--threads", "-1"], "--threads", ">= 0"),
    # resolutions (item 12): 0 divided by zero, 100000 asked for 114 TiB
    (["objects", "repair", "m.obj", "--out", "r.ply", "--remesh", "always", "--res", "0"], "--res", "[16, 256]"),
    (["objects", "repair", "m.obj", "--out", "r.ply", "--remesh", "always", "--res", "100000"], "--res",
     "[16, 256]"),
    (["reconstruct", "f", "--method", "svho", "--res", "0"], "--res", "multiple of 8"),
    (["eval", "ae", "--dataset", "d", "--out", "o", "--res", "100000"], "--res", "[16, 256]"),
    (["eval", "multiview", "--dataset", "d", "--out", "o", "--res", "60"], "--res", "multiple of 8"),
    # betas (item 16): 1e30 wrote a 1e28 m hand with rc 0
    (["hand", "export", "--betas", "1e30", *ZEROS9, "--out", "h.glb"], "--betas", "±10"),
    (["hand", "export", "--betas", "nan", *ZEROS9, "--out", "h.glb"], "--betas", "finite"),
    # plain-int / plain-float options that used to reach the code unchecked
    (["scene", "sample", "--width", "0", "--out", "s.json"], "--width", "at least 1"),
    (["scene", "sample", "--cameras", "-2", "--out", "s.json"], "--cameras", "at least 1"),
    (["eval", "meshes", "--pred", "p", "--gt", "g", "--samples", "-5"], "--samples", "at least 1"),
    (["eval", "multiview", "--dataset", "d", "--out", "o", "--max-views", "0"], "--max-views", "at least 1"),
    (["dataset", "hull-bank", "--out", "b", "--templates", "t", "--n", "2", "--corrupt-prob", "1.5"],
     "--corrupt-prob", "[0, 1]"),
    (["train", "svho", "--dataset", "d", "--out", "o", "--jitter", "-0.1"], "--jitter", ">= 0"),
    (["train", "ihoi", "--dataset", "d", "--out", "o", "--theta-jitter", "nan"], "--theta-jitter", "finite"),
    (["grasp", "--category", "can", "--scale-to", "0", "--out", "g"], "--scale-to", "positive"),
])
def test_bad_option_values_are_argparse_errors(argv, arg, text, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    last = _refused_by_argparse(argv, capsys)
    assert f"argument {arg}" in last and text in last, last
    assert not any(tmp_path.iterdir()), "nothing may be written"


def test_betas_within_range_still_work(tmp_path, capsys):
    out = tmp_path / "h.glb"
    assert main(["hand", "export", "--betas", "-3", "10", *["0"] * 8, "--out", str(out)]) == 0
    assert out.is_file()


@pytest.mark.parametrize("setting, text", [
    ("K=abc", "PVQVAEConfig.K expects an integer"),
    ("beta=NaN", "PVQVAEConfig.beta expects a finite number"),
    ("enc_channels=16", "enc_channels expects a JSON list of integers"),
    ("bogus=1", "not a PVQVAEConfig field"),
])
def test_set_values_of_the_wrong_type_name_the_key(setting, text, tmp_path, capsys):
    rc = main(["train", "ae", "--dataset", str(tmp_path / "nope"), "--part", "hand", "--config", "tiny",
               "--set", setting, "--out", str(tmp_path / "run"), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err
    assert err.startswith(f"error: --set {setting.split('=')[0]}") and text in err, err
    assert len(err.strip().splitlines()) == 1


def test_set_on_the_resolver_is_type_checked():
    from hoi_core.errors import InputError
    from hoi_core.models.resolver import resolver_config

    with pytest.raises(InputError, match=r"--set channels=abc: ResolverConfig.channels expects a JSON list"):
        resolver_config("tiny", {"channels": "abc"})
    assert resolver_config("tiny", {"channels": [4, 8]}).channels == (4, 8)


# --- files that are not UTF-8 or nested too deeply (item 15) ---------------------------------------

RANDOM = bytes(range(128, 256)) * 20          # never valid UTF-8
DEEP_JSON = "[" * 100_000 + "]" * 100_000


def _clear_error(argv, capsys, path) -> str:
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err and "RecursionError" not in err and "UnicodeDecodeError" not in err
    assert err.startswith("error: ") and str(path) in err, err
    assert len(err.strip().splitlines()) == 1, err
    return err


@pytest.mark.parametrize("content, text", [
    (RANDOM, "not UTF-8"),
    (b"a = " + b"[" * 100_000 + b"]" * 100_000, "nested too deeply"),
    (b"a = " + b"{b = " * 5000 + b"1" + b"}" * 5000, "nested too deeply"),
])
def test_plan_job_toml_not_utf8_or_deep(content, text, tmp_path, capsys):
    job = tmp_path / "j.toml"
    job.write_bytes(content)
    err = _clear_error(["plan", str(job), "--out", str(tmp_path / "p")], capsys, job)
    assert "not valid TOML" in err and text in err, err


@pytest.mark.parametrize("content, text", [(RANDOM, "not UTF-8"), (DEEP_JSON.encode(), "nested too deeply")])
def test_scene_check_json_not_utf8_or_deep(content, text, tmp_path, capsys):
    spec = tmp_path / "scene.json"
    spec.write_bytes(content)
    err = _clear_error(["scene", "check", str(spec)], capsys, spec)
    assert "not valid JSON" in err and text in err, err


@pytest.mark.parametrize("content, text", [(RANDOM, "utf-8"), (DEEP_JSON.encode(), "nested too deeply")])
def test_result_check_json_not_utf8_or_deep(content, text, tmp_path, capsys):
    res = tmp_path / "res"
    res.mkdir()
    (res / "result.json").write_bytes(content)
    err = _clear_error(["result", "check", str(res)], capsys, res / "result.json")
    assert "not valid JSON" in err and text in err, err


def test_result_from_frame_deep_json(tmp_path, capsys):
    frame = tmp_path / "frames" / "000000"
    frame.mkdir(parents=True)
    for name in ("scene.json", "annotations.json"):
        (frame / name).write_text(DEEP_JSON)
    rc = main(["result", "from-frame", str(frame), "--out", str(tmp_path / "r")])
    err = capsys.readouterr().err
    assert rc == 2 and "Traceback" not in err and "nested too deeply" in err, err
    assert str(frame) in err


def test_dataset_check_deep_dataset_json(tmp_path, capsys):
    ds = tmp_path / "ds"
    ds.mkdir()
    (ds / "dataset.json").write_text(DEEP_JSON)
    (ds / "index.jsonl").write_text("")
    rc = main(["dataset", "check", str(ds)])
    cap = capsys.readouterr()
    assert rc == 2 and "Traceback" not in cap.err and "RecursionError" not in cap.err
    assert cap.err.startswith("error: ") and "dataset.json" in cap.err and str(ds) in cap.err, cap.err


def test_plan_json_not_utf8_or_deep(tmp_path):
    from hoi_core.data.format import PlanError, read_plan

    for content, text in ((RANDOM, "cannot read"), (DEEP_JSON.encode(), "nested too deeply")):
        d = tmp_path / f"d{len(content)}"
        d.mkdir()
        (d / "plan.json").write_bytes(content)
        with pytest.raises(PlanError, match=text) as e:
            read_plan(d)
        assert os.fspath(d / "plan.json") in str(e.value)


def test_dataset_side_json_readers_not_utf8_or_deep(tmp_path):
    """`hoi dataset sdf`, the trainers' frame readers and the banks read annotations through one reader:
    a deep or non-UTF-8 annotations.json is a failed frame / an InputError naming the file."""
    from hoi_core.errors import InputError
    from hoi_core.geometry.dataset_sdf import process_dataset
    from hoi_core.train.datasets import frame_wTh

    for i, content in enumerate((RANDOM, DEEP_JSON.encode())):
        frame = tmp_path / f"ds{i}" / "frames" / "000000"
        frame.mkdir(parents=True)
        (frame / "annotations.json").write_bytes(content)
        rep = process_dataset(tmp_path / f"ds{i}", res=16, progress=False)
        assert rep["done"] == 0 and len(rep["failed"]) == 1
        assert "annotations.json" in rep["failed"][0][1] and "not valid JSON" in rep["failed"][0][1]
        with pytest.raises(InputError, match="not valid JSON"):
            frame_wTh(frame)


@pytest.mark.parametrize("shard", ["2/2", "1/0", "a/b", "1", "-1/2"])
@pytest.mark.parametrize("argv", [
    ["plan", "job.toml", "--out", "o"],
    ["dataset", "sdf-bank", "--out", "b", "--templates", "t", "--n", "2"],
    ["dataset", "hull-bank", "--out", "b", "--templates", "t", "--n", "2"],
])
def test_one_shard_parser_names_the_option(argv, shard, tmp_path, capsys, monkeypatch):
    """Issue 17 (one shard parser, four before): the planner, the renderer and both banks read --shard
    the same way, and nothing is created for a bad one."""
    monkeypatch.chdir(tmp_path)
    if argv[0] == "plan":
        (tmp_path / "job.toml").write_text("[job]\nname = 'x'\nframes = 2\nseed = 1\n")
    assert main([*argv, f"--shard={shard}"]) == 2
    err = capsys.readouterr().err
    assert "--shard" in err and "Traceback" not in err
    assert not (tmp_path / "o").exists() and not (tmp_path / "b").exists()


def test_renderer_shard_parser_is_the_same_rule():
    from render_jobs.job import JobError, parse_shard

    assert parse_shard("1/3") == (1, 3) and parse_shard(None) == (0, 1)
    for bad in ("2/2", "1/0", "a/b", "1"):
        with pytest.raises(JobError, match="--shard"):
            parse_shard(bad)
