"""Build the Blender extension zip: ``make extension`` (or ``python tools/build_extension.py``).

1. Stage ``build/extension/hoi_toolkit/``: the add-on package (``addon/``), the manifest
   (``blender_manifest.toml`` at the repository root) and ``_vendor/`` holding the light parts of
   the toolkit the add-on needs: ``hoi_core`` modules (imports rewritten to relative ones so the
   extension stays self-contained) and ``render_jobs`` (run as a child process, unchanged).
2. Which ``hoi_core`` modules: the import closure of the seeds below, found by reading the
   sources (ast). A module imported at module level must itself be light (standard library, numpy
   and Blender's own modules only) or the build fails naming the import chain; a module imported
   lazily (inside a function) is vendored only when it is light, so torch never enters the zip.
3. Run bpy's bundled extension CLI (``bl_pkg/cli/blender_ext.py``): ``build``, then ``validate``
   on the zip.

Usage: ``python tools/build_extension.py [--out-dir build] [--stage-only] [--no-validate]``.
Prints the zip's path on the last line.
"""
from __future__ import annotations

import argparse
import ast
import shutil
import subprocess
import sys
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = "hoi_toolkit"
SEEDS = ("hoi_core.result", "hoi_core.hand.numpy_hand", "hoi_core.hand.poses", "hoi_core.scene.spec",
         "hoi_core.progress")
VENDORED_PACKAGES = ("hoi_core", "render_jobs")
# modules a stock Blender provides besides the standard library
ALLOWED_EXTERNAL = {"numpy", "bpy", "mathutils", "bpy_extras", "gpu", "gpu_extras", "bmesh", "idprop",
                    "bl_math", "blf", "aud", "freestyle", "imbuf", "bl_ui", "addon_utils"}
DATA_SUFFIXES = {".npz", ".json", ".toml"}
MAX_DATA_BYTES = 20 * 1024 * 1024


class BuildError(RuntimeError):
    pass


def blender_ext_cli() -> Path:
    """bpy's bundled extension CLI (no Blender binary ships with the bpy wheel)."""
    import importlib.util

    spec = importlib.util.find_spec("bpy")
    if spec is None or not spec.submodule_search_locations:
        raise BuildError("bpy is not installed in this Python; run `make venv`")
    base = Path(list(spec.submodule_search_locations)[0])
    hits = sorted(base.glob("*/scripts/addons_core/bl_pkg/cli/blender_ext.py"))
    if not hits:
        raise BuildError(f"blender_ext.py not found under {base}")
    return hits[-1]


# ------------------------------------------------------------------------------------------------
# import analysis


def module_file(name: str) -> Path | None:
    p = ROOT.joinpath(*name.split("."))
    if (p / "__init__.py").is_file():
        return p / "__init__.py"
    if p.with_suffix(".py").is_file():
        return p.with_suffix(".py")
    return None


def _package_of(name: str, path: Path) -> str:
    return name if path.name == "__init__.py" else name.rpartition(".")[0]


def imports_of(name: str) -> list[tuple[str, bool, ast.stmt]]:
    """(absolute module name, at module level?, node) for every import statement of ``name``."""
    path = module_file(name)
    tree = ast.parse(path.read_text(encoding="utf-8"), str(path))
    pkg = _package_of(name, path)
    out = []

    def visit(node, top: bool):
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda)):
                visit(child, False)
                continue
            if isinstance(child, ast.Import):
                for a in child.names:
                    out.append((a.name, top, child))
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    parts = pkg.split(".")
                    base = ".".join(parts[: len(parts) - child.level + 1])
                    mod = f"{base}.{child.module}" if child.module else base
                else:
                    mod = child.module
                if mod == "__future__":
                    continue
                for a in child.names:  # `from pkg import submodule` imports the submodule
                    sub = f"{mod}.{a.name}"
                    out.append((sub if module_file(sub) else mod, top, child))
            visit(child, top)

    visit(tree, True)
    return out


def _internal(mod: str) -> bool:
    return mod.split(".")[0] in VENDORED_PACKAGES


def _parents(mod: str) -> list[str]:
    parts = mod.split(".")
    return [".".join(parts[:i]) for i in range(1, len(parts))]


def closure(seeds) -> tuple[set[str], set[str]]:
    """(modules needed at import time, modules imported lazily) for ``seeds``; raises BuildError
    when a module-level import chain reaches a package Blender does not ship."""
    stdlib = set(sys.stdlib_module_names)
    needed, lazy = set(), set()
    stack = [(s, (s,)) for s in seeds]
    while stack:
        mod, chain = stack.pop()
        if mod in needed:
            continue
        if module_file(mod) is None:
            raise BuildError(f"module {mod} not found (import chain: {' -> '.join(chain)})")
        needed.add(mod)
        for parent in _parents(mod):
            stack.append((parent, chain + (parent,)))
        for imp, top, _ in imports_of(mod):
            if _internal(imp):
                if top:
                    stack.append((imp, chain + (imp,)))
                else:
                    lazy.add(imp)
            elif top and imp.split(".")[0] not in stdlib | ALLOWED_EXTERNAL:
                raise BuildError(f"{mod} imports {imp} at module level, which Blender does not ship "
                                 f"(import chain: {' -> '.join(chain)})")
    return needed, lazy - needed


def vendored_modules(seeds) -> tuple[set[str], list[str]]:
    """All modules to vendor, and notes on the lazy imports left out."""
    needed, lazy = closure(seeds)
    notes = []
    pending = set(lazy)
    while pending:
        mod = pending.pop()
        if mod in needed or module_file(mod) is None:
            continue
        try:
            more, more_lazy = closure([mod])
        except BuildError as e:
            notes.append(f"left out {mod} (imported lazily; {e})")
            continue
        needed |= more
        pending |= more_lazy - needed
    return needed, notes


# ------------------------------------------------------------------------------------------------
# import rewriting (hoi_core absolute -> relative)


def rewrite_imports(name: str, source: str) -> str:
    """``source`` of hoi_core module ``name`` with ``hoi_core`` absolute imports made relative."""
    path = module_file(name)
    pkg = _package_of(name, path)
    depth = len(pkg.split("."))
    tree = ast.parse(source)
    lines = source.splitlines(keepends=True)
    edits = []
    for node in ast.walk(tree):
        new = None
        if isinstance(node, ast.ImportFrom) and node.level == 0 and node.module and (
                node.module == "hoi_core" or node.module.startswith("hoi_core.")):
            rest = node.module[len("hoi_core"):].lstrip(".")
            names = ", ".join(a.name + (f" as {a.asname}" if a.asname else "") for a in node.names)
            new = f"from {'.' * depth}{rest} import {names}"
        elif isinstance(node, ast.Import) and any(a.name.split(".")[0] == "hoi_core" for a in node.names):
            parts = []
            for a in node.names:
                if a.name.split(".")[0] != "hoi_core":
                    raise BuildError(f"{name}: mixed import statement at line {node.lineno}; split it")
                if not a.asname or "." not in a.name:
                    raise BuildError(f"{name}: `import {a.name}` at line {node.lineno} cannot be made "
                                     "relative; use `from hoi_core... import ...`")
                head, _, last = a.name.rpartition(".")
                rest = head[len("hoi_core"):].lstrip(".")
                parts.append(f"from {'.' * depth}{rest} import {last} as {a.asname}")
            new = "; ".join(parts)
        if new is not None:
            edits.append((node.lineno, node.col_offset, node.end_lineno, node.end_col_offset, new))
    offsets = [0]
    for ln in lines:
        offsets.append(offsets[-1] + len(ln))
    out = source
    for l0, c0, l1, c1, new in sorted(edits, reverse=True):
        a = offsets[l0 - 1] + len(lines[l0 - 1].encode()[:c0].decode(errors="ignore"))
        b = offsets[l1 - 1] + len(lines[l1 - 1].encode()[:c1].decode(errors="ignore"))
        out = out[:a] + new + out[b:]
    ast.parse(out)  # still valid Python
    return out


# ------------------------------------------------------------------------------------------------
# staging and building


def _copy_tree_py(src: Path, dst: Path) -> None:
    for p in sorted(src.rglob("*")):
        if "__pycache__" in p.parts or p.suffix in (".pyc", ".pyo") or p.name.startswith("."):
            continue
        rel = p.relative_to(src)
        if p.is_dir():
            continue
        if p.suffix == ".py" or p.suffix in DATA_SUFFIXES:
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(p, dst / rel)


def stage(out_dir: Path) -> tuple[Path, list[str]]:
    """Assemble the extension source folder; returns (folder, notes)."""
    manifest = tomllib.loads((ROOT / "blender_manifest.toml").read_text(encoding="utf-8"))
    if manifest.get("id") != PACKAGE:
        raise BuildError(f"blender_manifest.toml: id must be {PACKAGE!r}")
    sys.path.insert(0, str(ROOT))
    from hoi_core import __version__

    if manifest.get("version") != __version__:
        raise BuildError(f"blender_manifest.toml: version {manifest.get('version')!r} differs from "
                         f"hoi_core.__version__ {__version__!r}")
    dst = out_dir / "extension" / PACKAGE
    if dst.exists():
        shutil.rmtree(dst)
    dst.mkdir(parents=True)
    _copy_tree_py(ROOT / "addon", dst)
    shutil.copy2(ROOT / "blender_manifest.toml", dst / "blender_manifest.toml")
    for lic in ("LICENSE", "COPYING"):
        if (ROOT / lic).is_file():
            shutil.copy2(ROOT / lic, dst / lic)

    render_mods = [f"render_jobs.{p.stem}" for p in sorted((ROOT / "render_jobs").glob("*.py"))
                   if p.stem != "__init__"] if (ROOT / "render_jobs" / "__init__.py").is_file() else []
    seeds = [s for s in SEEDS if module_file(s) is not None]
    notes = [f"seed {s} not found: not vendored" for s in SEEDS if s not in seeds]
    mods, lazy_notes = vendored_modules(seeds + render_mods)
    notes += lazy_notes
    vendor = dst / "_vendor"
    data_bytes = 0
    for mod in sorted(mods):
        src = module_file(mod)
        rel = src.relative_to(ROOT)
        target = vendor / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        text = src.read_text(encoding="utf-8")
        if mod.split(".")[0] == "hoi_core":
            text = rewrite_imports(mod, text)
        target.write_text(text, encoding="utf-8")
        # data files beside a vendored module's package (e.g. hoi_core/hand/data/*.npz)
        if src.name == "__init__.py":
            for d in (src.parent, src.parent / "data", src.parent / "jobs"):
                for f in sorted(d.glob("*")) if d.is_dir() else []:
                    if f.is_file() and f.suffix in DATA_SUFFIXES:
                        t = vendor / f.relative_to(ROOT)
                        t.parent.mkdir(parents=True, exist_ok=True)
                        shutil.copy2(f, t)
                        data_bytes += f.stat().st_size
    if data_bytes > MAX_DATA_BYTES:
        raise BuildError(f"vendored data files total {data_bytes / 1e6:.1f} MB (limit {MAX_DATA_BYTES / 1e6:.0f} MB)")
    (vendor / "README.txt").write_text(
        "Vendored light parts of HOI Toolkit (hoi_core: imports made relative; render_jobs: unchanged,\n"
        "run in a child process with this folder on sys.path). Generated by tools/build_extension.py;\n"
        "do not edit. Modules:\n" + "".join(f"  {m}\n" for m in sorted(mods)), encoding="utf-8")
    return dst, notes


def run_cli(*args) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(blender_ext_cli()), *map(str, args)]
    p = subprocess.run(cmd, capture_output=True, text=True)
    if p.returncode != 0:
        raise BuildError(f"{' '.join(cmd)} failed (exit {p.returncode}):\n{p.stdout}{p.stderr}")
    return p


def build(out_dir: Path, validate: bool = True) -> Path:
    src, notes = stage(out_dir)
    for n in notes:
        print(f"note: {n}", file=sys.stderr)
    run_cli("validate", src)
    run_cli("build", "--source-dir", src, "--output-dir", out_dir)
    version = tomllib.loads((src / "blender_manifest.toml").read_text())["version"]
    zip_path = out_dir / f"{PACKAGE}-{version}.zip"
    if not zip_path.is_file():
        raise BuildError(f"the build did not write {zip_path}")
    if validate:
        run_cli("validate", zip_path)
    return zip_path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out-dir", default=str(ROOT / "build"), help="output folder (default build/)")
    ap.add_argument("--stage-only", action="store_true", help="only assemble the staging folder")
    ap.add_argument("--no-validate", action="store_true", help="skip validating the built zip")
    args = ap.parse_args(argv)
    out = Path(args.out_dir).resolve()
    try:
        if args.stage_only:
            src, notes = stage(out)
            for n in notes:
                print(f"note: {n}", file=sys.stderr)
            print(src)
        else:
            print(build(out, validate=not args.no_validate))
    except BuildError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
