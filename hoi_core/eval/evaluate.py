"""Evaluate predicted meshes against ground truth on disk: one pair or two folders of results.

Inputs (``pred`` and ``gt`` must be the same kind):

- two **mesh files** (``.npz`` with vertices/faces, or anything trimesh reads: ``.ply``, ``.obj``…)
  — one pair, evaluated as ``part`` (hand or object);
- two **result folders** (``result.json``, see docs/result-format.md) — one pair; the hand-frame
  meshes ``hand``/``object`` are compared;
- two **folders of result folders** — matched by sub-folder name; a GT sample with no prediction
  (or an unreadable one) is a failure, reported with its id, never dropped.

:func:`evaluate_paths` returns a JSON-ready dict; :func:`write_csv` writes one row per sample.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from hoi_core.errors import InputError
from hoi_core.eval import metrics as M
from hoi_core.eval import protocols

MESH_SUFFIXES = (".npz", ".ply", ".obj", ".off", ".stl", ".glb", ".gltf")


def load_mesh_file(path) -> tuple[np.ndarray, np.ndarray]:
    """(vertices, faces) of a mesh file; raises MeshFailure when it cannot be read."""
    path = Path(path)
    try:
        if path.suffix.lower() == ".npz":
            with np.load(path, allow_pickle=False) as z:
                return np.asarray(z["vertices"]), np.asarray(z["faces"])
        import trimesh

        m = trimesh.load(path, force="mesh", process=False)
        return np.asarray(m.vertices), np.asarray(m.faces)
    except Exception as e:  # noqa: BLE001 - any read error is this sample's reported failure
        raise M.MeshFailure(f"{path}: cannot read mesh ({type(e).__name__}: {e})") from None


def _kind(p: Path) -> str:
    if p.is_file():
        if p.suffix.lower() not in MESH_SUFFIXES:
            raise InputError(f"{p}: not a mesh file (expected one of {', '.join(MESH_SUFFIXES)})")
        return "file"
    if p.is_dir():
        if (p / "result.json").is_file():
            return "result"
        return "folder"
    raise InputError(f"{p}: no such file or folder")


def _read_result_parts(folder: Path) -> dict:
    """{"hand": (v,f)|None, "object": (v,f)|None} in the hand frame; raises MeshFailure."""
    from hoi_core.result import read_result

    try:
        r = read_result(folder)
    except Exception as e:  # noqa: BLE001 - a broken result folder is a reported failure
        raise M.MeshFailure(f"{folder}: cannot read result ({e})") from None
    out = {}
    for part in ("hand", "object"):
        m = getattr(r, part)
        out[part] = None if m is None else (m.vertices, m.faces)
    return out


def _parts_tuple(part: str) -> tuple:
    return ("hand", "object") if part == "both" else (part,)


def _eval_result_pair(pred_dir: Path, gt_dir: Path, parts, align, n, seed, interaction) -> dict:
    try:
        gt = _read_result_parts(gt_dir)
        pred = _read_result_parts(pred_dir)
    except M.MeshFailure as e:
        return {"alignment": None, "n_samples": n, "seed": seed, "hand": None, "object": None,
                "failures": [{"part": p, "reason": str(e)} for p in parts]}
    return M.evaluate_pair(pred["hand"], gt["hand"], pred["object"], gt["object"], parts=parts,
                           align=align, n=n, seed=seed, interaction=interaction)


def evaluate_paths(pred, gt, part: str = "both", align: str = "gf", n: int = M.N_SAMPLES,
                   seed: int = 0, interaction: bool = False) -> dict:
    """Evaluate ``pred`` against ``gt`` (files, result folders, or folders of them); see module doc."""
    if part not in ("hand", "object", "both"):
        raise InputError(f"--part must be hand, object or both, got {part!r}")
    if align not in M.ALIGNMENTS:
        raise InputError(f"--align must be one of {', '.join(M.ALIGNMENTS)}, got {align!r}")
    pred, gt = Path(pred), Path(gt)
    kp, kg = _kind(pred), _kind(gt)
    if kp != kg:
        raise InputError(f"--pred {pred} is a {kp} but --gt {gt} is a {kg}; give two of the same kind")
    proto = protocols.for_alignment(align)
    parts = _parts_tuple(part)
    head = {"protocol": proto.name, "align": align, "n_samples": int(n), "seed": int(seed),
            "parts": list(parts), "pred": str(pred), "gt": str(gt)}

    if kp == "file":
        if part == "both":
            raise InputError("--part: two mesh files are one part; say --part hand or --part object")
        if align == "gf" and part == "object":
            raise InputError("--align gf registers the predicted hand to the GT hand, so it needs "
                             "hand meshes: pass result folders, or use --align hand-frame")
        failures = []
        meshes = {}
        for name, p in (("pred", pred), ("gt", gt)):
            try:
                meshes[name] = load_mesh_file(p)
            except M.MeshFailure as e:
                failures.append({"part": part, "reason": str(e)})
                meshes[name] = None
        if failures:
            rec = {"alignment": None, "hand": None, "object": None, "failures": failures}
        elif part == "hand":
            rec = M.evaluate_pair(meshes["pred"], meshes["gt"], parts=("hand",), align=align, n=n,
                                  seed=seed, hand_thresholds_mm=proto.hand_thresholds_mm)
        else:
            rec = M.evaluate_pair(None, None, meshes["pred"], meshes["gt"], parts=("object",),
                                  align=align, n=n, seed=seed,
                                  object_thresholds_mm=proto.object_thresholds_mm)
        return {**head, "mode": "pair", **_flatten(rec, parts)}

    if kp == "result":
        rec = _eval_result_pair(pred, gt, parts, align, n, seed, interaction)
        return {**head, "mode": "pair", **_flatten(rec, parts)}

    # two folders of result folders
    gt_ids = sorted(d.name for d in gt.iterdir() if d.is_dir() and (d / "result.json").is_file())
    if not gt_ids:
        raise InputError(f"--gt {gt}: no result folders (sub-folders with result.json) inside")
    pred_ids = {d.name for d in pred.iterdir() if d.is_dir()}
    records = []
    for i in _progress(gt_ids, "eval"):
        if i not in pred_ids:
            rec = {"alignment": None, "hand": None, "object": None,
                   "failures": [{"part": p, "reason": "no prediction with this name"} for p in parts]}
        else:
            rec = _eval_result_pair(pred / i, gt / i, parts, align, n, seed, interaction)
        rec["id"] = i
        records.append(rec)
    summ = M.summarize(records, parts)
    out = {**head, "mode": "folders", "n": len(records),
           "unmatched_predictions": sorted(pred_ids - set(gt_ids)),
           "failures": summ["failures"]}
    if len(parts) == 1:
        s = summ["parts"][parts[0]]
        out["chamfer_cm2"], out["fscore"] = s["chamfer_cm2"], s["fscore"]
        out["evaluated"] = s["evaluated"]
        out["chamfer_cm2_median"] = s.get("chamfer_cm2_median")
    else:
        out["chamfer_cm2"] = {p: summ["parts"][p]["chamfer_cm2"] for p in parts}
        out["fscore"] = {p: summ["parts"][p]["fscore"] for p in parts}
        out["evaluated"] = {p: summ["parts"][p]["evaluated"] for p in parts}
        out["chamfer_cm2_median"] = {p: summ["parts"][p].get("chamfer_cm2_median") for p in parts}
    out["alignment"] = align
    if "interaction" in summ:
        out["interaction"] = summ["interaction"]
    out["samples"] = [{"id": r["id"], **_flatten(r, parts)} for r in records]
    return out


def _flatten(rec: dict, parts) -> dict:
    """Per-sample record → the JSON keys chamfer_cm2 / fscore (per part when both)."""
    out = {"alignment": rec.get("alignment"), "failures": rec.get("failures", [])}
    if len(parts) == 1:
        r = rec.get(parts[0])
        out["chamfer_cm2"] = None if r is None else r["chamfer_cm2"]
        out["fscore"] = {} if r is None else r["fscore"]
    else:
        out["chamfer_cm2"] = {p: (rec.get(p) or {}).get("chamfer_cm2") for p in parts}
        out["fscore"] = {p: (rec.get(p) or {}).get("fscore", {}) for p in parts}
    if "interaction" in rec:
        out["interaction"] = rec["interaction"]
    return out


def _progress(items, desc):
    try:
        from tqdm import tqdm

        return tqdm(items, desc=desc, unit="sample", leave=False)
    except ImportError:  # pragma: no cover - tqdm is a dependency
        return items


def write_csv(result: dict, path) -> Path:
    """One row per sample (folders mode): id, status, chamfer/fscore per part, failure reasons."""
    path = Path(path)
    parts = result["parts"]
    samples = result.get("samples") or [{"id": "pair", **{k: result.get(k) for k in
                                                         ("chamfer_cm2", "fscore", "failures")}}]
    cols = ["id", "status"]
    ths = {}
    for p in parts:
        pr = protocols.for_alignment(result["align"])
        ths[p] = [M.mm_key(t) for t in (pr.hand_thresholds_mm if p == "hand" else pr.object_thresholds_mm)]
        cols += [f"chamfer_cm2_{p}"] + [f"fscore@{k}_{p}" for k in ths[p]]
    cols.append("failure")
    from hoi_core import atomic

    with atomic.open_write(path, "w", newline="") as fh:   # no temporary left behind on failure
        w = csv.writer(fh)
        w.writerow(cols)
        for s in samples:
            row = [s["id"], "failed" if s.get("failures") else "ok"]
            for p in parts:
                cd = s["chamfer_cm2"] if len(parts) == 1 else (s["chamfer_cm2"] or {}).get(p)
                fs = s["fscore"] if len(parts) == 1 else (s["fscore"] or {}).get(p, {})
                row.append("" if cd is None else f"{cd:.6g}")
                row += ["" if (fs or {}).get(k) is None else f"{fs[k]:.6g}" for k in ths[p]]
            row.append("; ".join(f"{f['part']}: {f['reason']}" for f in s.get("failures", [])))
            w.writerow(row)
    return path
