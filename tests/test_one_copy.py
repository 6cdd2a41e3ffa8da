"""One copy of each small shared helper (field report R2, D3–D9, D14–D15): this test reads the
sources (ast, no imports) and fails, naming file:line, when a new copy appears.

- atomic outputs: ``os.replace`` / ``os.rename`` / ``Path.rename`` only in ``hoi_core/atomic.py``
  (vendored into the Blender extension, so the renderer and the add-on use it too);
- rotations: Rodrigues (``sin`` and ``cos`` of an angle with a ``K @ K`` term) only in
  ``hoi_core/geometry/transforms.py`` and its torch twin ``hoi_core/hand/model.py``; scipy's
  ``Rotation`` is not a copy;
- look-at: a ``look_at*`` function, or a camera basis crossed with a world "up" vector, only in
  ``transforms.py`` and the SceneSpec's standard-library twin (``hoi_core/scene/spec.py``, its
  geometry in ``primitives.py``); a function that calls one of them is a wrapper, not a copy;
- rigid checks (``RᵀR`` against the identity) only in ``transforms.py`` and spec's stdlib twin;
- the hand grid's centre and side only in ``hoi_core/geometry/grid.py``; the mask labels only in
  ``hoi_core/data/format.py``;
- JSON files (a dataset's, a bank's, a job's, a ``--cameras`` list) are parsed only by
  ``hoi_core.data.format.read_json`` (a corrupt, non-UTF-8 or too deeply nested file is the caller's
  error naming the file, never a traceback): a ``json.load``/``json.loads`` elsewhere in the product or
  ``tools/`` must be one of :data:`JSON_NOT_FILES` (strings that are not a user's file, or parsers
  that already name their errors), each listed with why.

The ``duplicates`` tool (tool library) lists the pairs of places sharing six or more lines; these
rules cover the copies it found that a rename would hide from it.
"""
from __future__ import annotations

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PRODUCT = ("hoi_core", "render_jobs", "addon")
EVERYWHERE = PRODUCT + ("tools", "bench", "tests")

ATOMIC_HOME = {"hoi_core/atomic.py"}
ROTATION_HOMES = {"hoi_core/geometry/transforms.py", "hoi_core/hand/model.py"}
# the standard-library twins of the SceneSpec (spec.py; its geometry helpers moved to primitives.py)
LOOK_AT_HOMES = {"hoi_core/geometry/transforms.py", "hoi_core/scene/spec.py", "hoi_core/scene/primitives.py"}
RIGID_HOMES = {"hoi_core/geometry/transforms.py", "hoi_core/scene/spec.py"}
GRID_HOME = {"hoi_core/geometry/grid.py"}
LABEL_HOME = {"hoi_core/data/format.py"}
# "file:function" → why its json.load(s) is not a raw read of a user's JSON file
JSON_NOT_FILES = {
    "hoi_core/data/format.py:read_json": "the one reader",
    "hoi_core/data/format.py:parse_index": "index.jsonl lines, one at a time (a bad line is skipped and reported)",
    "hoi_core/data/format.py:read_plan": "plan.json's checked reader: every failure a PlanError naming the file",
    "hoi_core/scene/spec.py:load": "the SceneSpec parser (NaN/Infinity as field errors): a SpecError naming the file",
    "hoi_core/data/check.py:_json": "hoi dataset check: an unreadable file is a reported problem, not an error",
    "hoi_core/cli/jsonout.py:last_object": "a command's captured --json stdout line",
    "hoi_core/cli/train.py:_overrides": "a --set KEY=VALUE value",
    "hoi_core/cli/train.py:report": "training log lines (a torn line is skipped)",
    "hoi_core/progress.py:parse": "a progress line",
    "hoi_core/grasp/library.py:decode_entry": "an npz entry's metadata string",
    "hoi_core/train/grasp_bank.py:load_samples": "an npz shard's metadata string",
    "hoi_core/train/common.py:load_train_state": "a checkpoint's metadata string",
    "hoi_core/models/checkpoint.py:read_header": "a safetensors header's metadata string",
    "render_jobs/writer.py:frame_scene_json": "a deep copy (json.loads(json.dumps(...)))",
}


def _files(folders, test_modules: bool = True):
    """(path relative to the repository, path) of the Python files under ``folders``. Test modules
    (``test_*.py``) may hold a reference formula to test against; ``test_modules=False`` leaves
    them out (their fixtures, conftest.py and builders stay in)."""
    for top in folders:
        for p in sorted((ROOT / top).rglob("*.py")):
            if "__pycache__" in p.parts or p.name.startswith("."):
                continue
            if not test_modules and p.name.startswith("test_"):
                continue
            yield p.relative_to(ROOT).as_posix(), p


_TREES: dict = {}


def _tree(path: Path):
    if path not in _TREES:
        src = path.read_text(encoding="utf-8")
        _TREES[path] = (src, ast.parse(src, str(path)))
    return _TREES[path]


def _functions(tree):
    for node in ast.walk(tree):
        if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
            yield node


def _sources(folders, homes, test_modules: bool = True):
    """(relative path, source, ast) of every file under ``folders`` except the ``homes``."""
    for rel, p in _files(folders, test_modules):
        if rel not in homes:
            yield (rel, *_tree(p))


def _leaf_functions(src, tree):
    """(function node, its source) of the functions that hold no nested function (a nested one is
    judged on its own)."""
    for fn in _functions(tree):
        if not any(f is not fn for f in _functions(fn)):
            yield fn, ast.get_source_segment(src, fn) or ""


def _called_names(node) -> set[str]:
    out = set()
    for n in ast.walk(node):
        if isinstance(n, ast.Call):
            f = n.func
            out.add(f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", ""))
    return out


def _report(offenders, what):
    assert not offenders, f"{what} (use the one home; see this test's docstring):\n" + "\n".join(sorted(offenders))


# ------------------------------------------------------------------------------------- atomic writes

def _rename_calls(tree):
    """``os.replace(…)``, ``os.rename(…)`` and ``<path>.rename(…)`` / ``<path>.replace(…)`` calls
    (``str.replace`` takes two arguments, a ``Path``'s one)."""
    for n in ast.walk(tree):
        if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute):
            f = n.func
            if isinstance(f.value, ast.Name) and f.value.id == "os" and f.attr in ("replace", "rename", "renames"):
                yield n
            elif f.attr in ("rename", "replace") and len(n.args) == 1 and not n.keywords and not (
                    isinstance(f.value, ast.Name) and f.value.id == "dataclasses"):
                yield n


def test_atomic_renames_only_in_hoi_core_atomic():
    bad = []
    for rel, _, tree in _sources(PRODUCT + ("tools", "bench"), ATOMIC_HOME):
        bad += [f"{rel}:{n.lineno}: {ast.unparse(n)}" for n in _rename_calls(tree)]
    _report(bad, "a temporary file or folder renamed into place outside hoi_core/atomic.py")


# ------------------------------------------------------------------------------------- rotations

_SELF_PRODUCT = re.compile(r"\b(\w+)\s*@\s*\1\b|\b(\w+)\.dot\(\s*\2\s*\)|matmul\(\s*(\w+)\s*,\s*\3\s*\)")


def test_rodrigues_only_in_transforms():
    bad = []
    for rel, src, tree in _sources(EVERYWHERE, ROTATION_HOMES, test_modules=False):
        for fn, body in _leaf_functions(src, tree):
            if "sin(" in body and "cos(" in body and _SELF_PRODUCT.search(body):
                bad.append(f"{rel}:{fn.lineno}: def {fn.name} (Rodrigues: sin, cos and K @ K)")
            elif re.fullmatch(r"_?(rodrigues|axis_angle_to_matrix)", fn.name):
                bad.append(f"{rel}:{fn.lineno}: def {fn.name}")
    _report(bad, "a Rodrigues copy outside hoi_core/geometry/transforms.py (numpy) and hand/model.py (torch)")


# ------------------------------------------------------------------------------------- look-at

_UP_CROSS = re.compile(r"cross\(\s*\w+\s*,\s*(up\b|[\[(]\s*0(\.0)?\s*,\s*0(\.0)?\s*,\s*1(\.0)?\s*[\])])")


def test_look_at_only_in_transforms_and_spec():
    bad = []
    for rel, src, tree in _sources(EVERYWHERE, LOOK_AT_HOMES):
        for fn in _functions(tree):
            if fn.name.lower().startswith(("look_at", "_look_at", "lookat")):
                if not any(c.lower().startswith(("look_at", "lookat")) for c in _called_names(fn)):
                    bad.append(f"{rel}:{fn.lineno}: def {fn.name} (does not call the one look_at_cTw)")
        for i, line in enumerate(src.splitlines(), 1):
            code = line.split("#", 1)[0]
            if _UP_CROSS.search(code) and not Path(rel).name.startswith("test_"):
                bad.append(f"{rel}:{i}: {line.strip()} (a camera basis from a world up vector)")
    _report(bad, "a look-at copy outside hoi_core/geometry/transforms.py and the stdlib twin in scene/spec.py")


# ------------------------------------------------------------------------------------- rigid checks

_RTR = re.compile(r"\b(\w+)\.T\s*@\s*\1\b|\b(\w+)\s*@\s*\2\.T\b")


def test_rigid_check_only_in_transforms_and_spec():
    bad = []
    for rel, src, tree in _sources(PRODUCT, RIGID_HOMES):
        for fn, body in _leaf_functions(src, tree):
            if _RTR.search(body) and "eye(3)" in body and ("allclose" in body or "abs(" in body):
                bad.append(f"{rel}:{fn.lineno}: def {fn.name} (R^T R against I: use transforms.is_rigid)")
    _report(bad, "a rigid-matrix check with its own tolerance outside hoi_core/geometry/transforms.py")


# ------------------------------------------------------------------------------------- constants

def _number(n):
    if isinstance(n, ast.UnaryOp) and isinstance(n.op, ast.USub):
        v = _number(n.operand)
        return None if v is None else -v
    if isinstance(n, ast.Constant) and isinstance(n.value, (int, float)) and not isinstance(n.value, bool):
        return float(n.value)
    return None


def test_grid_centre_and_side_only_in_grid_py():
    from hoi_core.geometry import grid

    centre, side = tuple(float(c) for c in grid.HAND_GRID_CENTER), float(grid.HAND_GRID_SIDE)
    bad = []
    for rel, _, tree in _sources(PRODUCT, GRID_HOME):
        for n in ast.walk(tree):
            if isinstance(n, (ast.Tuple, ast.List)) and len(n.elts) == 3:
                if tuple(_number(e) for e in n.elts) == centre:
                    bad.append(f"{rel}:{n.lineno}: {ast.unparse(n)} (HAND_GRID_CENTER)")
            targets = []
            if isinstance(n, ast.AnnAssign) and n.value is not None:
                targets = [(n.target, n.value)]
            elif isinstance(n, ast.Assign):
                targets = [(t, n.value) for t in n.targets]
            elif isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)):
                a = n.args
                pos = a.posonlyargs + a.args
                targets = list(zip(pos[len(pos) - len(a.defaults):], a.defaults))
                targets += [(k, d) for k, d in zip(a.kwonlyargs, a.kw_defaults) if d is not None]
            for t, v in targets:
                name = getattr(t, "id", None) or getattr(t, "arg", None) or getattr(t, "attr", "") or ""
                if "side" in name.lower() and _number(v) == side:
                    bad.append(f"{rel}:{n.lineno}: {name} = {ast.unparse(v)} (HAND_GRID_SIDE)")
    _report(bad, "the hand grid's centre or side re-typed outside hoi_core/geometry/grid.py")


def test_mask_labels_only_in_format_py():
    """A dict of the class names to numbers (``{"hand": 1, "object": 2, ...}``) or a ``keep=(1, 2)``
    default re-types hoi_core.data.format.LABELS."""
    bad = []
    for rel, _, tree in _sources(PRODUCT, LABEL_HOME):
        for n in ast.walk(tree):
            if isinstance(n, ast.Dict):
                keys = {k.value for k in n.keys if isinstance(k, ast.Constant) and isinstance(k.value, str)}
                nums = [_number(v) for v in n.values]
                if {"hand", "object"} <= keys and len(keys) >= 3 and all(v is not None for v in nums):
                    bad.append(f"{rel}:{n.lineno}: {ast.unparse(n)[:80]} (LABELS)")
            if isinstance(n, (ast.FunctionDef, ast.AsyncFunctionDef)) and "mask" in n.name:
                for d in n.args.defaults + [d for d in n.args.kw_defaults if d is not None]:
                    if isinstance(d, ast.Tuple) and all(_number(e) is not None for e in d.elts) and d.elts:
                        bad.append(f"{rel}:{n.lineno}: def {n.name}(... {ast.unparse(d)}) (LABELS)")
    _report(bad, "mask labels re-typed outside hoi_core/data/format.py")


# ------------------------------------------------------------------------------------- JSON readers

def _json_parses(tree):
    """(line, enclosing function name or "<module>", source) of each ``json.load(…)`` / ``json.loads(…)``."""
    out = []

    def visit(node, fn):
        for ch in ast.iter_child_nodes(node):
            name = ch.name if isinstance(ch, (ast.FunctionDef, ast.AsyncFunctionDef)) else fn
            if (isinstance(ch, ast.Call) and isinstance(ch.func, ast.Attribute) and ch.func.attr in ("load", "loads")
                    and isinstance(ch.func.value, ast.Name) and ch.func.value.id == "json"):
                out.append((ch.lineno, fn, ast.unparse(ch)))
            visit(ch, name)

    visit(tree, "<module>")
    return out


def test_json_files_only_through_the_one_reader():
    bad, used = [], set()
    for rel, _, tree in _sources(PRODUCT + ("tools",), set(), test_modules=False):
        for line, fn, call in _json_parses(tree):
            key = f"{rel}:{fn}"
            if key in JSON_NOT_FILES:
                used.add(key)
            else:
                bad.append(f"{rel}:{line}: {call} in {fn} (use hoi_core.data.format.read_json(path, what, error=...))")
    _report(bad, "a raw JSON parse outside the one reader (or add it to JSON_NOT_FILES with why)")
    assert used == set(JSON_NOT_FILES), f"stale JSON_NOT_FILES entries: {sorted(set(JSON_NOT_FILES) - used)}"


def test_the_rules_catch_the_copies_they_name(tmp_path):
    """Each rule finds the copy it was written for (so a rule cannot silently stop matching)."""
    src = '''
import os, numpy as np
def rodrigues(aa):
    th = np.linalg.norm(aa); K = skew(aa / th)
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K
def look_at(eye, target):
    z = target - eye
    x = np.cross(z, [0, 0, 1.0])
    return x
def _rigid(T):
    R = T[:3, :3]
    return np.allclose(R.T @ R, np.eye(3), atol=1e-5)
def save(tmp, path):
    os.replace(tmp, path)
    (path / "a.tmp").replace(path / "a")
'''
    tree = ast.parse(src)
    assert len(list(_rename_calls(tree))) == 2
    fns = {f.name: ast.get_source_segment(src, f) for f in _functions(tree)}
    assert _SELF_PRODUCT.search(fns["rodrigues"]) and not _SELF_PRODUCT.search(fns["look_at"])
    assert _UP_CROSS.search(fns["look_at"]) and _RTR.search(fns["_rigid"])
    assert not _UP_CROSS.search("y = np.cross(z, x)") and not _RTR.search("a = R @ p.T")
    assert not list(_rename_calls(ast.parse('s = "a".replace("a", "b")')))
    reads = _json_parses(ast.parse('import json\ndef meta(p):\n    return json.loads(p.read_text())\n'
                                   'x = json.load(open("a.json"))\n'))
    assert [(fn, line) for line, fn, _ in reads] == [("meta", 3), ("<module>", 4)]
