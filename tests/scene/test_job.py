"""Job TOML validation: every error names the file and the key."""
from __future__ import annotations

from pathlib import Path

import pytest

from hoi_core.scene.job import JobError, load_job, parse_int_range

REPO = Path(__file__).resolve().parents[2]
MIN = '[job]\nframes = 3\nseed = 1\n'


def _write(tmp_path, text, name="job.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_shipped_jobs_are_valid():
    demo = load_job(REPO / "render_jobs/jobs/demo.toml")
    assert demo.frames <= 4 and demo.render["width"] <= 192 and 4 <= demo.settings.views <= 8
    assert demo.render["samples"] <= 16
    train = load_job(REPO / "render_jobs/jobs/train.toml")
    assert train.frames >= 1000 and train.settings.views == 8 and train.settings.clutter == (0, 3)
    assert set(train.test_categories) == {"mug", "box", "ball", "banana", "drill", "spray_bottle"}
    assert not set(train.frame_settings("train").categories) & set(train.test_categories)
    assert set(train.frame_settings("test").categories) == set(train.test_categories)


def test_svho_jobs_hold_out_what_they_say():
    """The shipped model's training jobs and its four held-out sets (docs/svho.md)."""
    from hoi_core.objects import OBMAN_CATEGORIES, UNSEEN_CATEGORIES

    jobs = {n: load_job(REPO / f"render_jobs/jobs/{n}.toml") for n in (
        "svho_cpu", "svho_cpu_more", "svho_test_instances_clean", "svho_test_instances_clutter",
        "svho_test_categories_clean", "svho_test_categories_clutter")}
    seeds = {j.seed for j in jobs.values()}
    assert len(seeds) == len(jobs)                       # every set draws its own object instances
    for n in ("svho_cpu", "svho_cpu_more"):
        assert set(jobs[n].frame_settings("train").categories) <= set(OBMAN_CATEGORIES)
    assert all(jobs["svho_cpu_more"].frame_split(i) != "test" for i in range(jobs["svho_cpu_more"].frames))
    for n, j in jobs.items():
        if not n.startswith("svho_test_"):
            continue
        assert all(j.frame_split(i) == "test" for i in range(j.frames)), n
        cats = set(j.frame_settings("test").categories)
        assert cats == set(OBMAN_CATEGORIES if "instances" in n else UNSEEN_CATEGORIES), n
        assert j.settings.clutter == ((0, 0) if n.endswith("clean") else (3, 3)), n
        assert j.render == jobs["svho_cpu"].render and j.settings.views == 8


def test_defaults_and_frame_derivations(tmp_path):
    j = load_job(_write(tmp_path, MIN))
    assert j.settings.views == 8 and j.settings.rig == "dexycb" and j.render["width"] == 256
    assert j.settings.categories[:2] == ("bottle", "bowl")
    seeds = [j.frame_seed(i) for i in range(100)]
    assert len(set(seeds)) == 100 and seeds == [j.frame_seed(i) for i in range(100)]
    splits = [j.frame_split(i) for i in range(2000)]
    assert 0.75 < splits.count("train") / 2000 < 0.85 and splits.count("test") > 100
    assert j.frame_id(12) == "000012"
    j2 = load_job(_write(tmp_path, MIN.replace("seed = 1", "seed = 2"), "b.toml"))
    assert j2.frame_seed(0) != j.frame_seed(0)


@pytest.mark.parametrize("extra,key", [
    ("", None),
    ("[scene]\nclutter = [3, 1]\n", "[scene].clutter"),
    ("[scene]\nclutter = -1\n", "[scene].clutter"),
    ("[scene]\nclutter = \"lots\"\n", "[scene].clutter"),
    ("[scene]\nrig = \"kinect\"\n", "[scene].rig"),
    ("[scene]\nviews = 0\n", "[scene].views"),
    ("[scene]\nview = 8\n", "[scene].view"),
    ("[scene]\nheld_prob = 1.5\n", "[scene].held_prob"),
    ("[scene]\ndistance = [0.5]\n", "[scene].distance"),
    ("[scene]\nside = \"both\"\n", "[scene].side"),
    ("[render]\nwidth = 0\n", "[render].width"),
    ("[render]\nsamples = 1.5\n", "[render].samples"),
    ("[render]\ndenoise = \"yes\"\n", "[render].denoise"),
    ("[render]\ndevice = \"tpu\"\n", "[render].device"),
    ("[objects]\ncategories = [\"spoon\"]\n", "[objects].categories"),
    ("[objects]\ncategories = []\n", "[objects]"),
    ("[objects]\nmeshes = [\"nope.obj\"]\n", "[objects].meshes"),
    ("[objects]\nmesh_units = \"ft\"\n", "[objects].mesh_units"),
    ("[splits]\ntrain = 0.5\n", "[splits]"),
    ("[splits]\ntrain = 1.2\nval = -0.2\ntest = 0.0\n", "[splits].val"),
    ("[splits]\ntest_categories = [\"obman\"]\n", "[splits].test_categories"),
    ("[grasp]\ncandidates = 0\n", "[grasp].candidates"),
    ("[grasp]\nfast = 1\n", "[grasp].fast"),
    ("[cameras]\nn = 1\n", "[cameras]"),
])
def test_bad_values_name_file_and_key(tmp_path, extra, key):
    p = _write(tmp_path, MIN + extra)
    if key is None:
        load_job(p)
        return
    with pytest.raises(JobError) as ei:
        load_job(p)
    msg = str(ei.value)
    assert str(p) in msg and key in msg, msg


def test_missing_required_and_unreadable(tmp_path):
    with pytest.raises(JobError, match=r"\[job\]\.frames: missing"):
        load_job(_write(tmp_path, "[job]\nseed = 1\n"))
    with pytest.raises(JobError, match=r"\[job\]\.seed: missing"):
        load_job(_write(tmp_path, "[job]\nframes = 1\n"))
    with pytest.raises(JobError, match="not valid TOML"):
        load_job(_write(tmp_path, "[job\nframes = 1\n"))
    with pytest.raises(JobError, match="not found"):
        load_job(tmp_path / "missing.toml")


def test_mesh_paths_resolve_relative_to_the_job_file(tmp_path):
    (tmp_path / "meshes").mkdir()
    (tmp_path / "meshes" / "a.obj").write_text("v 0 0 0\n")
    j = load_job(_write(tmp_path, MIN + '[objects]\ncategories = []\nmeshes = ["meshes/a.obj"]\n'))
    assert j.settings.mesh_files == (str(tmp_path / "meshes" / "a.obj"),) and j.settings.categories == ()


def test_int_range_parser():
    assert parse_int_range("0..3") == (0, 3) and parse_int_range("2") == (2, 2)
    for bad in ("3..1", "-1", "a..b", "1..2..3"):
        with pytest.raises(Exception, match="expected|need"):
            parse_int_range(bad, "--clutter")


# --- issue 17 (hardening): object sizes and upper bounds --------------------------------------
def _cube_obj(path, side):
    import trimesh

    trimesh.creation.box(extents=(side, side, side)).export(path)
    return path


def test_mesh_in_the_wrong_unit_is_refused_at_load_time(tmp_path):
    """Field report item 2: a 1e6 m cube in [objects].meshes (units m) was planned as a valid scene."""
    _cube_obj(tmp_path / "giant.obj", 1e6)
    p = _write(tmp_path, MIN + '[objects]\ncategories = []\nmeshes = ["giant.obj"]\nmesh_units = "m"\n')
    with pytest.raises(JobError) as ei:
        load_job(p)
    msg = str(ei.value)
    for part in (str(p), "[objects].meshes", "'giant.obj'", "mesh_units = 'm'", "1e+06 m long",
                 "a hand grasps objects of 1 cm to 1 m", "[objects].mesh_units", "[objects].mesh_scale_to"):
        assert part in msg, msg
    # rescaled it is fine; so is a mesh whose unit is right
    assert load_job(_write(tmp_path, MIN + '[objects]\ncategories = []\nmeshes = ["giant.obj"]\n'
                                          'mesh_scale_to = 0.15\n')).settings.mesh_scale_to == 0.15
    _cube_obj(tmp_path / "cm.obj", 15.0)
    load_job(_write(tmp_path, MIN + '[objects]\ncategories = []\nmeshes = ["cm.obj"]\nmesh_units = "cm"\n'))
    with pytest.raises(JobError, match=r"\[objects\]\.meshes: 'cm\.obj' with mesh_units = 'm': object is 15 m long"):
        load_job(_write(tmp_path, MIN + '[objects]\ncategories = []\nmeshes = ["cm.obj"]\n'))
    _cube_obj(tmp_path / "small.obj", 5.0)
    with pytest.raises(JobError, match=r"\[objects\]\.meshes: 'small\.obj' with mesh_units = 'mm': object is 0\.005 m"):
        load_job(_write(tmp_path, MIN + '[objects]\ncategories = ["can"]\nmeshes = ["small.obj"]\nmesh_units = "mm"\n'))
    with pytest.raises(JobError, match=r"\[objects\]\.mesh_scale_to: must lie in \[0\.01, 1\] m"):
        load_job(_write(tmp_path, MIN + '[objects]\ncategories = []\nmeshes = ["giant.obj"]\nmesh_scale_to = 1.5\n'))


def test_planner_skips_a_mesh_of_the_wrong_size_it_is_handed_directly(tmp_path):
    """compose_scene (SceneSettings built without a job file, e.g. `hoi scene sample --object`)
    applies the same bounds: the mesh is an unusable source, named with its size."""
    from hoi_core.scene import sample as SA

    giant = str(_cube_obj(tmp_path / "giant.obj", 1e6))
    SA._MESH_CACHE.clear()
    st = SA.SceneSettings(views=1, categories=(), mesh_files=(giant,), attempts=1)
    with pytest.raises(SA.SceneError, match=r"no usable object source: .*giant\.obj.*1e\+06 m long"):
        SA.compose_scene(0, st, out_dir=str(tmp_path / "s"), write=False)


@pytest.mark.parametrize("extra, key, allowed", [
    ("[scene]\nclutter = 100000\n", "[scene].clutter", "[0, 32]"),
    ("[scene]\nclutter = [0, 33]\n", "[scene].clutter", "[0, 32]"),
    ("[grasp]\ncandidates = 1000000000\n", "[grasp].candidates", "[1, 64]"),
    ("[grasp]\nlibrary_size = 65\n", "[grasp].library_size", "[1, 64]"),
    ("[grasp]\nattempts = 21\n", "[grasp].attempts", "[1, 20]"),
])
def test_sizes_have_upper_bounds_naming_key_and_range(tmp_path, extra, key, allowed):
    """Field report item 12: clutter = 100000 hung planning, candidates = 1e9 asked 149 GiB."""
    p = _write(tmp_path, MIN + extra)
    with pytest.raises(JobError) as ei:
        load_job(p)
    msg = str(ei.value)
    assert str(p) in msg and key in msg and allowed in msg, msg


def test_frames_upper_bound_and_the_largest_values_allowed(tmp_path):
    with pytest.raises(JobError, match=r"\[job\]\.frames: must lie in \[1, 1000000\], got 2000000000"):
        load_job(_write(tmp_path, "[job]\nframes = 2000000000\nseed = 1\n"))
    with pytest.raises(JobError, match=r"\[grasp\]\.candidates: expected an integer, got 1000000000\.0"):
        load_job(_write(tmp_path, MIN + "[grasp]\ncandidates = 1e9\n"))
    j = load_job(_write(tmp_path, "[job]\nframes = 1000000\nseed = 1\n[scene]\nclutter = [0, 32]\n"
                                  "[grasp]\ncandidates = 64\nlibrary_size = 64\nattempts = 20\n"))
    assert (j.frames, j.settings.clutter, j.settings.grasp_candidates, j.settings.attempts) == (1000000, (0, 32), 64, 20)
    assert j.frame_id(j.frames - 1) == "999999"


def test_job_settings_annotation_names_scene_settings():
    """Job.settings is annotated with the class it holds (it read ``"object"``)."""
    import typing

    from hoi_core.scene import compose
    from hoi_core.scene.job import Job

    assert typing.get_type_hints(Job, globalns=vars(compose))["settings"] is compose.SceneSettings
