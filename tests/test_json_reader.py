"""One JSON reader for the files a user can hand us (issue 17, "remaining JSON readers"):
``hoi_core.data.format.read_json``. A corrupt, non-UTF-8 or too deeply nested file at each place that
reads one is the command's own error naming the file (the CLI: ``error: ...``, exit 2), never a
traceback. tests/test_one_copy.py keeps new raw ``json.load`` calls out."""
from __future__ import annotations

import argparse
import json

import numpy as np
import pytest

from hoi_core.cli.main import main
from hoi_core.data import format as fmt
from hoi_core.errors import InputError

NOT_JSON = b"{not json"
NOT_UTF8 = b"\xff"
DEEP = ("[" * 100_000 + "]" * 100_000).encode()
BAD = {"not-json": NOT_JSON, "not-utf8": NOT_UTF8, "deep": DEEP}


def _cli_refuses(argv, path, capsys):
    rc = main([str(a) for a in argv])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert "Traceback" not in err and "RecursionError" not in err and err.startswith("error: "), err
    assert str(path) in err, err
    return err


# ------------------------------------------------------------------------------------- the reader

@pytest.mark.parametrize("kind", sorted(BAD))
def test_reader_names_the_file_in_the_callers_error(tmp_path, kind):
    class MyError(RuntimeError):
        pass

    p = tmp_path / "x.json"
    p.write_bytes(BAD[kind])
    with pytest.raises(MyError) as e:
        fmt.read_json(p, "a test file", error=MyError)
    assert str(p) in str(e.value) and "not valid JSON" in str(e.value)
    with pytest.raises(InputError, match="not valid JSON"):   # the default: the CLI's exit-2 error
        fmt.read_json(p)


def test_reader_missing_file_object_check_and_values(tmp_path):
    p = tmp_path / "x.json"
    with pytest.raises(InputError, match=r"x\.json: missing \(what it is for\)"):
        fmt.read_json(p, "what it is for")
    p.write_text("[1, 2]")
    assert fmt.read_json(p) == [1, 2]
    with pytest.raises(InputError, match="a JSON list, not an object"):
        fmt.read_json(p, want_object=True)
    p.write_text('{"a": 1.5}')
    assert fmt.read_json(p, want_object=True) == {"a": 1.5}


def test_the_dataset_layer_reader_is_the_one_reader():
    from hoi_core.data import frames

    assert frames.read_json is fmt.read_json


# ------------------------------------------------------------------------------------- banks

@pytest.mark.parametrize("kind", sorted(BAD))
@pytest.mark.parametrize("bank", ["sdf-bank", "hull-bank"])
def test_bank_json_corrupt_is_a_cli_error(tmp_path, capsys, kind, bank):
    out = tmp_path / "bank"
    out.mkdir()
    (out / "bank.json").write_bytes(BAD[kind])
    _cli_refuses(["dataset", bank, "--out", out, "--templates", tmp_path / "t", "--n", "1"], out / "bank.json", capsys)


@pytest.mark.parametrize("kind", sorted(BAD))
def test_hull_bank_loader_and_sdf_bank_index_name_a_corrupt_bank_json(tmp_path, kind):
    from hoi_core.train.hull_bank import load_bank
    from hoi_core.train.sdf_bank import write_index

    (tmp_path / "bank.json").write_bytes(BAD[kind])
    with pytest.raises(InputError, match="bank.json: not valid JSON"):
        load_bank(tmp_path)
    with pytest.raises(InputError, match="bank.json: not valid JSON"):
        write_index(tmp_path)


# ------------------------------------------------------------------------------------- frames, folders

@pytest.mark.parametrize("kind", sorted(BAD))
def test_raycast_frame_meshes_corrupt_scene_json(tmp_path, kind):
    from hoi_core.estimate.raycast import frame_meshes
    from render_jobs.writer import write_ply

    (tmp_path / "meshes").mkdir()
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float64)
    for part in ("hand", "object"):
        write_ply(str(tmp_path / "meshes" / f"{part}.ply"), v, np.array([[0, 1, 2]]))
    (tmp_path / "scene.json").write_bytes(BAD[kind])
    with pytest.raises(InputError, match="scene.json: not valid JSON"):
        frame_meshes(tmp_path)
    (tmp_path / "scene.json").write_text("{}")
    meshes = frame_meshes(tmp_path)
    assert [m[2] for m in meshes] == [1, 2] and meshes[0][0].dtype == np.float64
    assert np.array_equal(meshes[1][0], v) and meshes[1][1].tolist() == [[0, 1, 2]]


@pytest.mark.parametrize("kind", sorted(BAD))
def test_merge_corrupt_dataset_json_is_a_cli_error(tmp_path, capsys, kind):
    src = tmp_path / "a"
    src.mkdir()
    (src / "job.toml").write_text("[job]\nframes = 1\nseed = 1\n")
    (src / "dataset.json").write_bytes(BAD[kind])
    _cli_refuses(["dataset", "merge", src, "--out", tmp_path / "out"], src / "dataset.json", capsys)


@pytest.mark.parametrize("kind", sorted(BAD))
def test_cached_real_import_with_a_corrupt_dataset_json(tmp_path, monkeypatch, kind):
    from hoi_core.data import real

    monkeypatch.setenv("HOI_CACHE_DIR", str(tmp_path / "cache"))
    spec = f"obman:{tmp_path / 'obman'}"
    out = real.import_dir(*real.parse_spec(spec)[:2], "train", None, {})
    out.mkdir(parents=True)
    (out / "index.jsonl").write_text("")
    (out / "dataset.json").write_bytes(BAD[kind])
    with pytest.raises(InputError, match="an unreadable cached import") as e:
        real.resolve_dataset(spec, "train", quiet=True)
    assert str(out / "dataset.json") in str(e.value)


@pytest.mark.parametrize("kind", sorted(BAD))
def test_planner_skips_a_corrupt_planned_scene_json(tmp_path, kind):
    """The resumed folder's planner check reads the planned specs' meta: an unreadable one says
    nothing (skipped, no traceback); the next one decides."""
    from hoi_core.scene.job import load_job
    from hoi_core.scene.plan import _keep_folder_planner

    (tmp_path / "job.toml").write_text("[job]\nframes = 3\nseed = 1\n")
    job = load_job(tmp_path / "job.toml")
    for name, content in (("000000", BAD[kind]), ("000001", json.dumps({"meta": {}}).encode())):
        (tmp_path / "out" / "plan" / name).mkdir(parents=True)
        (tmp_path / "out" / "plan" / name / "scene.json").write_bytes(content)
    kept = _keep_folder_planner(job, str(tmp_path / "out"))
    assert kept.settings.object_pool == 0 and kept.settings.grasp_library is False
    (tmp_path / "out" / "plan" / "000001" / "scene.json").unlink()
    assert _keep_folder_planner(job, str(tmp_path / "out")) is job


@pytest.mark.parametrize("kind", sorted(BAD))
def test_result_json_corrupt_is_a_cli_error(tmp_path, capsys, kind):
    (tmp_path / "result.json").write_bytes(BAD[kind])
    err = _cli_refuses(["result", "check", tmp_path], tmp_path / "result.json", capsys)
    assert "not valid JSON" in err


# ------------------------------------------------------------------------------------- the renderer

@pytest.mark.parametrize("kind", sorted(BAD))
def test_render_job_corrupt_dataset_json(tmp_path, kind):
    from render_jobs.job import JobError, ensure_dataset_json

    (tmp_path / "dataset.json").write_bytes(BAD[kind])
    with pytest.raises(JobError, match="not valid JSON .*remove it to start the dataset again") as e:
        ensure_dataset_json(str(tmp_path))
    assert str(tmp_path / "dataset.json") in str(e.value)


def test_render_job_dataset_json_not_an_object(tmp_path):
    from render_jobs.job import JobError, ensure_dataset_json

    (tmp_path / "dataset.json").write_text("[2]")
    with pytest.raises(JobError, match="not an object"):
        ensure_dataset_json(str(tmp_path))


@pytest.mark.parametrize("kind", sorted(BAD))
def test_texture_view_corrupt_cameras_file(tmp_path, capsys, kind):
    from render_jobs import texture_view

    cams = tmp_path / "cams.json"
    cams.write_bytes(BAD[kind])
    with pytest.raises(texture_view.TextureViewError, match="not valid JSON"):
        texture_view.cameras_from_args(argparse.Namespace(result=str(tmp_path), views=None, cameras=str(cams)))
    rc = texture_view.main([str(tmp_path), "--out", str(tmp_path / "out"), "--cameras", str(cams)])
    err = capsys.readouterr().err
    assert rc == 2 and err.startswith("error: ") and str(cams) in err and "Traceback" not in err, err


@pytest.mark.parametrize("kind", sorted(BAD))
def test_preview_corrupt_items_json(tmp_path, capsys, kind):
    from render_jobs import preview

    items = tmp_path / "items.json"
    items.write_bytes(BAD[kind])
    assert preview.main([str(items)]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and str(items) in err and "not valid JSON" in err, err

