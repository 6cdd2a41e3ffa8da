"""The Reconstruct panel's Method (Image only, iHOI, SVHO): property defaults, the `hoi reconstruct`
command line built for each method (checked against the CLI's own argument parser), the scene
cameras route without a wrist frame, and the panel drawn for each method. No reconstruction runs
here (SVHO's end-to-end runs are in test_addon_reconstruct.py); the child processes are replaced
by a recorder, except one real iHOI child that stops at its (invalid) checkpoint."""
from __future__ import annotations

import argparse
import json
import os
import shutil

import pytest

METHODS = ("IMAGE_ONLY", "IHOI", "SVHO")


class _Job:
    """Stands in for process.BackgroundJob: records the command line, starts nothing."""

    def __init__(self, argv, **kw):
        self.argv = [str(a) for a in argv]
        self.cancelled = False

    def cancel(self):
        self.cancelled = True


@pytest.fixture
def recorder(registered, monkeypatch):
    monkeypatch.setattr(registered.process, "BackgroundJob", _Job)
    return registered.operators.jobs


def _cli(argv):
    """The argv (after ``python -m hoi_core``) parsed by the CLI's own ``reconstruct`` parser."""
    from hoi_core.cli import reconstruct

    p = argparse.ArgumentParser(prog="hoi")
    reconstruct.register(p.add_subparsers(dest="cmd"))
    return p.parse_args(argv)


def _start(jobs, ctx):
    run = jobs.start_reconstruct(ctx)
    for d in run.cleanup:  # never begun: nothing else to undo
        shutil.rmtree(d, ignore_errors=True)
    return run.job.argv


def test_method_property_defaults(registered):
    import bpy

    s = bpy.context.scene.hoi.reconstruct
    assert (s.method, s.refine, s.checkpoint, s.source) == ("IMAGE_ONLY", True, "", "FRAME")
    rna = s.bl_rna.properties
    items = rna["method"].enum_items
    assert [i.identifier for i in items] == ["IMAGE_ONLY", "IHOI", "SVHO"]
    assert [i.name for i in items] == ["Image only", "iHOI", "SVHO"]
    assert all(i.description for i in items)
    assert "wrist" in items["SVHO"].description
    assert "hand" in items["IHOI"].description
    assert rna["refine"].name == "Refine Hand"
    assert "Method" in rna["checkpoint"].description and "Empty: the shipped model" in rna["checkpoint"].description
    assert registered.props.RECONSTRUCT_METHODS == {"IMAGE_ONLY": "image-only", "IHOI": "ihoi", "SVHO": "svho"}


def test_frame_folder_command_line_per_method(recorder, tmp_path):
    """Frame folder source: ``--method`` and each method's flags; the checkpoint only where the
    method has one and it is set; the texture options, views and result folder as before."""
    import bpy

    from addon_fixtures import make_frame

    jobs, ctx = recorder, bpy.context
    frame, _ = make_frame(tmp_path)
    ck = tmp_path / "model.safetensors"
    ck.write_bytes(b"")
    s = ctx.scene.hoi.reconstruct
    s.source, s.frame_dir, s.views = "FRAME", str(frame), "0, 2"
    seen = {}
    for i, (method, refine, checkpoint, texture) in enumerate([
            ("IMAGE_ONLY", True, "", False), ("IMAGE_ONLY", True, str(ck), True),
            ("IHOI", True, "", False), ("IHOI", False, str(ck), True),
            ("SVHO", True, "", False), ("SVHO", True, str(ck), True)]):
        s.method, s.refine, s.checkpoint, s.texture, s.texture_size = method, refine, checkpoint, texture, 256
        s.out_dir = str(tmp_path / f"r{i}")
        argv = _start(jobs, ctx)
        assert argv[1:5] == ["-m", "hoi_core", "reconstruct", str(frame)]  # argv[4]: the frame
        a = _cli(argv[3:])
        assert (a.frame, a.views, a.out) == (str(frame), "0,2", str(tmp_path / f"r{i}"))
        assert a.method == jobs.props.RECONSTRUCT_METHODS[method]
        assert a.wrist == ("gt" if method == "SVHO" else "estimate")
        assert "--wrist" not in argv or method == "SVHO"
        assert a.no_refine == (method == "IHOI" and not refine) and not a.carve
        # image-only: the panel has no --object resolver+svho, so no checkpoint
        assert a.checkpoint == (str(ck) if checkpoint and method != "IMAGE_ONLY" else None)
        assert (a.texture, a.texture_size) == (texture, 256 if texture else 1024)
        assert (a.object_mode, a.res, a.per_view) == (None, None, False)
        seen[(method, refine, bool(checkpoint))] = argv
    assert "--no-refine" in seen[("IHOI", False, True)] and "--no-refine" not in seen[("IHOI", True, False)]
    assert not any("--prior" in argv for argv in seen.values())            # off by default
    # Refine with Prior (Image only): the shipped G-HOP prior, with the category when one is typed
    s.method, s.texture = "IMAGE_ONLY", False
    for i, cat in enumerate(("", " mug ")):
        s.prior, s.prior_category, s.out_dir = True, cat, str(tmp_path / f"p{i}")
        a = _cli(_start(jobs, ctx)[3:])
        assert (a.prior, a.prior_category) == ("", cat.strip() or None)
    s.method = "IHOI"                                                       # not an iHOI option
    s.out_dir = str(tmp_path / "p2")
    assert _cli(_start(jobs, ctx)[3:]).prior is None
    s.prior = False
    assert not (tmp_path / "r0").exists()  # nothing ran


def test_checkpoint_and_frame_checks_follow_the_method(recorder, tmp_path):
    """A set checkpoint must exist where the method uses one (ignored for Image only); a folder of
    views without scene.json is enough for Image only and iHOI, not for SVHO (annotated wrist)."""
    import bpy

    from addon_fixtures import make_frame

    jobs, ctx = recorder, bpy.context
    frame, _ = make_frame(tmp_path)
    s = ctx.scene.hoi.reconstruct
    s.frame_dir, s.views, s.checkpoint = str(frame), "0,1", str(tmp_path / "missing.safetensors")
    for method in ("IHOI", "SVHO"):
        s.method = method
        with pytest.raises(jobs.UserError, match="Checkpoint .* does not exist"):
            jobs.start_reconstruct(ctx)
    s.method, s.out_dir = "IMAGE_ONLY", str(tmp_path / "r1")
    assert "--checkpoint" not in _start(jobs, ctx)

    s.checkpoint = ""
    capture = tmp_path / "capture"  # photos + cameras only
    shutil.copytree(frame / "views", capture / "views")
    s.frame_dir = str(capture)
    for i, method in enumerate(("IMAGE_ONLY", "IHOI")):
        s.method, s.out_dir = method, str(tmp_path / f"c{i}")
        assert _start(jobs, ctx)[4] == str(capture)
    s.method = "SVHO"
    with pytest.raises(jobs.UserError, match="expected scene.json and views/"):
        jobs.start_reconstruct(ctx)
    s.method, s.frame_dir = "IHOI", str(tmp_path)
    with pytest.raises(jobs.UserError, match="expected views/"):
        jobs.start_reconstruct(ctx)


def _scene_with_camera(registered, tmp_path):
    """One camera with a photo as its background (as an artist sets it up) and an empty at the wrist."""
    from addon_fixtures import make_frame
    from test_addon_reconstruct import artist_cameras

    frame, res = make_frame(tmp_path)
    (frame / "annotations.json").write_text(json.dumps({"hand": {"wTh": res.wTh.tolist(), "side": "right"}}))
    _, wrist = artist_cameras(registered, frame, ["00"])
    return wrist


def test_scene_cameras_per_method(recorder, registered, tmp_path):
    """Scene cameras: SVHO needs the wrist frame (``--wrist gt`` on the annotation written from it);
    Image only and iHOI estimate the wrist and take only its hand side, so they run without one."""
    import bpy

    jobs, ctx = recorder, bpy.context
    wrist = _scene_with_camera(registered, tmp_path)
    wrist["hoi_side"] = "left"
    s = ctx.scene.hoi.reconstruct
    s.source, s.wrist = "SCENE", wrist
    n_objs = len(bpy.data.objects)
    frames = {}

    def start(method, out):
        s.method, s.out_dir = method, str(tmp_path / out)
        run = jobs.start_reconstruct(ctx)
        frame = run.job.argv[4]
        frames[out] = {n: json.loads(open(os.path.join(frame, n)).read())
                       for n in ("scene.json", "annotations.json") if os.path.exists(os.path.join(frame, n))}
        for d in run.cleanup:
            shutil.rmtree(d)
        return _cli(run.job.argv[3:])

    for method in METHODS:  # with the wrist empty: all three write its frame and side
        a = start(method, method)
        assert a.method == jobs.props.RECONSTRUCT_METHODS[method] and a.views == "0"
        assert a.wrist == ("gt" if method == "SVHO" else "estimate")
        assert frames[method]["scene.json"]["hand"]["side"] == "left"
        assert "wTh" in frames[method]["annotations.json"]["hand"]

    bpy.data.objects.remove(wrist)
    n_objs -= 1
    s.method, s.out_dir = "SVHO", str(tmp_path / "svho-no-wrist")
    with pytest.raises(jobs.UserError, match="no wrist frame"):
        jobs.start_reconstruct(ctx)
    for method in ("IMAGE_ONLY", "IHOI"):
        a = start(method, f"{method}-no-wrist")
        assert a.method == jobs.props.RECONSTRUCT_METHODS[method] and a.wrist == "estimate"
        written = frames[f"{method}-no-wrist"]
        assert written == {"scene.json": {**written["scene.json"], "hand": {"side": "right"}}}  # no pose
        assert len(bpy.data.objects) == n_objs  # the stand-in wrist is gone
    assert not bpy.data.objects.get("hoi side (right)")


class _Layout:
    """Records what a panel draws and checks it against bpy's RNA: property names, the keyword
    arguments of UILayout.prop/label/operator, icons and operator ids."""

    def __init__(self, log):
        self.log = log
        self.use_property_split = self.use_property_decorate = False

    @staticmethod
    def _check(fn, kw):
        import bpy

        params = bpy.types.UILayout.bl_rna.functions[fn].parameters
        assert set(kw) <= set(params.keys()), (fn, kw)
        if "icon" in kw:
            assert kw["icon"] in params["icon"].enum_items.keys(), kw["icon"]

    def prop(self, data, name, **kw):
        assert name in data.bl_rna.properties.keys(), name
        self._check("prop", kw)
        self.log.append(name)

    def label(self, **kw):
        self._check("label", kw)
        self.log.append(("label", kw.get("text", "")))

    def operator(self, idname, **kw):
        import bpy

        self._check("operator", kw)
        cat, op = idname.split(".")
        assert hasattr(getattr(bpy.ops, cat), op), idname
        self.log.append(("operator", idname))

    def row(self, **kw):
        return self

    column = box = row


class _Panel:
    def __init__(self):
        self.drawn = []
        self.layout = _Layout(self.drawn)


@pytest.mark.parametrize("method", METHODS)
def test_panel_draws_each_method(registered, method):
    """Method first, then only its options: Checkpoint for iHOI and SVHO, Refine Hand for iHOI;
    Wrist with scene cameras (optional, its hand side only, for Image only and iHOI)."""
    import bpy

    s = bpy.context.scene.hoi.reconstruct
    s.method = method
    panel = registered.ui.HOI_PT_reconstruct
    for source in ("FRAME", "SCENE"):
        for texture in (False, True):
            s.source, s.texture = source, texture
            p = _Panel()
            panel.draw(p, bpy.context)
            props = [x for x in p.drawn if isinstance(x, str)]
            assert props[0] == "method"
            assert ("checkpoint" in props) == (method != "IMAGE_ONLY")
            assert ("refine" in props) == (method == "IHOI")
            assert ("prior" in props) == (method == "IMAGE_ONLY") and "prior_category" not in props
            assert ("wrist" in props) == (source == "SCENE")
            assert ("frame_dir" in props and "views" in props) == (source == "FRAME")
            assert ("texture_size" in props) == texture and "out_dir" in props
            labels = " ".join(x[1] for x in p.drawn if x[0] == "label")
            assert ("hand side" in labels) == (source == "SCENE" and method != "SVHO")
            assert p.drawn[-1] == ("operator", "hoi.reconstruct")
    s.texture = False


def test_ihoi_child_accepts_the_command_line(registered, tmp_path):
    """One real `hoi reconstruct --method ihoi --no-refine --checkpoint BAD` child: the CLI takes
    the add-on's command line and stops at the checkpoint; the error is reported, nothing imported."""
    import bpy

    from addon_fixtures import make_frame

    frame, _ = make_frame(tmp_path)
    ck = tmp_path / "ihoi.safetensors"
    ck.write_bytes(b"not a checkpoint")
    s = bpy.context.scene.hoi.reconstruct
    s.method, s.refine, s.source = "IHOI", False, "FRAME"
    s.frame_dir, s.views, s.checkpoint, s.out_dir = str(frame), "0", str(ck), str(tmp_path / "rec")
    n = len(bpy.data.collections)
    with pytest.raises(RuntimeError, match="HOI reconstruct failed") as e:
        bpy.ops.hoi.reconstruct()
    msg = str(e.value)
    assert "checkpoint" in msg and str(ck) in msg
    assert "usage:" not in msg and "unrecognized arguments" not in msg and "invalid choice" not in msg
    assert len(bpy.data.collections) == n and not (tmp_path / "rec").exists()
