"""Evaluate one pred/gt pair into a flat record, and summarize records (used by `sato_jax.evaluate`).

A record has the keys `pred, gt, nc, cd, hd, f1`, with `--uv` also `l2_stretch, area_distortion,
angle_distortion, sym_dirichlet, uv_islands, uv_charts` of the prediction and the same metrics of
the ground truth's own islands prefixed `gt_`, `pred_island_source` / `gt_island_source` (where each
side's islands came from: ids, uv, groups or one) and `warnings`; with `--clean` `pred_clean` /
`gt_clean` (what the PyMeshLab clean-up removed); and `error` (None, or why the pair failed; then the
metrics that could not be computed are None). A bad or missing prediction is a failed record,
never an exception.
"""

from __future__ import annotations

import dataclasses
import math
import pathlib
import sys

import numpy as np

from sato_jax.eval.distortion import METRIC_NAMES
from sato_jax.eval.metrics import DEFAULT_F1_THRESHOLD, DEFAULT_NUM_POINTS, mesh_metrics
from sato_jax.eval.unwrap import bpy_available, unwrap, unwrap_distortion, write_uv_obj
from sato_jax.mesh import Mesh, MeshLoadError, load_mesh, skipped_faces_note
from sato_jax.mesh.obj import obj_group_islands

GEOMETRY_KEYS = ("nc", "cd", "hd", "f1")
UV_KEYS = METRIC_NAMES + ("uv_islands", "uv_charts")
GT_UV_KEYS = tuple(f"gt_{k}" for k in UV_KEYS)
ISLAND_SOURCE_KEYS = ("pred_island_source", "gt_island_source")
CLEAN_KEYS = ("pred_clean", "gt_clean")
# Failures a bad input may raise; anything else is a bug and propagates.
EXPECTED_ERRORS = (MeshLoadError, ValueError, RuntimeError, np.linalg.LinAlgError)


@dataclasses.dataclass(frozen=True)
class EvalOptions:
    num_points: int = DEFAULT_NUM_POINTS
    seed: int = 0
    threshold: float = DEFAULT_F1_THRESHOLD
    same_samples: bool = False
    uv: bool = False
    uv_backend: str = "lscm"
    uv_out: pathlib.Path | None = None
    pred_islands: str = "auto"  # where each side's island ids come from: one of ISLAND_SOURCES
    gt_islands: str = "auto"
    clean: bool = False  # PyMeshLab clean-up of both meshes before the metrics (eval/clean.py)


# auto: the file's explicit island ids (OBJ g island_K, GLB _ISLAND, PLY island), else its UV
# connectivity, else one island with a warning; ids / uv: only that source (an error when absent;
# vt is the old name of uv); groups: the OBJ's g/o lines, whatever their names; one: one island.
ISLAND_SOURCES = ("auto", "ids", "uv", "vt", "groups", "one")


def load_with_islands(path: pathlib.Path, islands: str) -> tuple[Mesh, str, str | None]:
    """load_mesh with face_island from the named source (`ISLAND_SOURCES`) → (mesh, the source
    used: "ids", "uv", "groups" or "one", a warning or None). Never falls back silently: "auto" on
    a file with neither island ids nor UVs gives one island and a warning; "ids", "uv" and
    "groups" raise MeshLoadError naming the file when it lacks that source."""
    if islands not in ISLAND_SOURCES:
        raise ValueError(f"unknown island source {islands!r}; choose from {ISLAND_SOURCES}")
    mode = {"ids": "ids", "uv": "uv", "vt": "uv"}.get(islands, "auto")
    mesh = load_mesh(path, islands=mode)
    one = np.zeros(mesh.num_faces, np.int64)
    if islands == "one":
        return dataclasses.replace(mesh, face_island=one), "one", None
    if islands == "groups":
        if path.suffix.lower() != ".obj":
            raise MeshLoadError(path, "island ids from groups need an OBJ file")
        return dataclasses.replace(mesh, face_island=obj_group_islands(path, mesh.num_faces)), "groups", None
    if mesh.face_island is not None:
        return mesh, mesh.island_source or mode, None
    if islands == "auto":
        warning = f"{path}: no island ids and no texture coordinates; unwrapping it as one island"
        return dataclasses.replace(mesh, face_island=one), "one", warning
    what = (
        "island ids (OBJ g island_K groups, GLB _ISLAND / PLY island attribute)" if mode == "ids" else "UVs"
    )
    raise MeshLoadError(path, f"--islands {islands}: the file has no {what}")


def _uv_record(mesh: Mesh, options: EvalOptions, out_path: pathlib.Path | None) -> dict:
    layout = unwrap(mesh, options.uv_backend)
    if out_path is not None:
        write_uv_obj(out_path, mesh.vertices, layout)
    got = unwrap_distortion(mesh, layout).as_dict()
    record = {name: got[name] for name in METRIC_NAMES}
    record.update(uv_islands=layout.num_islands, uv_charts=layout.num_charts)
    return record


def empty_record(pred: pathlib.Path | None, gt: pathlib.Path, options: EvalOptions) -> dict:
    keys = GEOMETRY_KEYS + ((UV_KEYS + GT_UV_KEYS + ISLAND_SOURCE_KEYS) if options.uv else ())
    keys += CLEAN_KEYS if options.clean else ()
    record = {"pred": None if pred is None else str(pred), "gt": str(gt), **dict.fromkeys(keys)}
    if options.uv:
        record["warnings"] = []
    return {**record, "error": None}


def _load_side(path: pathlib.Path, islands: str, options: EvalOptions, record: dict, side: str) -> Mesh:
    mesh, source, warning = load_with_islands(path, islands)
    skipped = skipped_faces_note(path, mesh.skipped_faces, mesh.first_skip)
    if skipped:  # the metrics see the mesh without those faces: say so, with or without --uv
        print(f"warning: {skipped}", file=sys.stderr)
        if options.uv:
            record["warnings"].append(skipped)
    if options.uv:
        record[f"{side}_island_source"] = source
        if warning:
            record["warnings"].append(warning)
            print(f"warning: {warning}", file=sys.stderr)
    if options.clean:
        from sato_jax.eval.clean import clean_mesh  # pymeshlab only when asked

        if options.uv and options.uv_backend in ("bpy", "auto"):
            bpy_available()  # bpy must load before pymeshlab (see eval/clean.py)

        mesh, record[f"{side}_clean"] = clean_mesh(mesh)
    return mesh


def evaluate_pair(
    pred_path: pathlib.Path | None, gt_path: pathlib.Path, options: EvalOptions
) -> tuple[dict, Mesh | None, Mesh | None]:
    """Record for one pair plus the loaded (pred, gt) meshes (None where loading failed)."""
    record = empty_record(pred_path, gt_path, options)
    pred = gt = None
    stage = "gt"
    try:
        gt = _load_side(gt_path, options.gt_islands, options, record, "gt")
        if pred_path is None:
            raise ValueError(f"no prediction named {gt_path.stem}.* in the pred directory")
        stage = "pred"
        pred = _load_side(pred_path, options.pred_islands, options, record, "pred")
        stage = "metrics"
        got = mesh_metrics(
            pred, gt, options.num_points, options.seed, options.threshold, options.same_samples
        )
        record.update({k: getattr(got, k) for k in GEOMETRY_KEYS})
        if options.uv:
            stage = "uv"
            out = None if options.uv_out is None else options.uv_out / f"{pred_path.stem}_uv.obj"
            record.update(_uv_record(pred, options, out))
            stage = "gt uv"
            record.update({f"gt_{k}": v for k, v in _uv_record(gt, options, None).items()})
    except EXPECTED_ERRORS as err:
        # MeshLoadError already names the file; other messages get the stage that failed.
        record["error"] = str(err) if isinstance(err, MeshLoadError) else f"{stage}: {err}"
    return record, pred, gt


def _mean(values: list) -> float | None:
    """Mean of the values that were computed (None: not computed); an inf stays in (a collapsed UV
    chart is the worst result, not a missing one), so the mean is then inf."""
    arr = np.array([v for v in values if v is not None], dtype=np.float64)
    return float(arr.mean()) if len(arr) else None


def summarize(records: list[dict], unmatched_pred: list[pathlib.Path], options: EvalOptions) -> dict:
    """The final `"summary": true` object: counts, failures and the means over successful pairs.

    A failed pair (bad, empty or missing prediction, unreadable gt) is excluded from the means and
    counted in `failed`; `evaluated` pairs are the ones the means cover. `records` hold the raw
    values: a metric that is inf for some pair (a UV chart collapsed to zero area) has an inf mean,
    and `non_finite_pairs` counts such pairs per metric (absent when there are none).
    """
    ok = [r for r in records if r["error"] is None]
    keys = GEOMETRY_KEYS + ((UV_KEYS + GT_UV_KEYS) if options.uv else ())
    non_finite = {
        k: n for k in keys if (n := sum(isinstance(r[k], float) and not math.isfinite(r[k]) for r in ok))
    }
    summary = {
        "summary": True,
        "pairs": len(records),
        "evaluated": len(ok),
        "failed": len(records) - len(ok),
        **{k: _mean([r[k] for r in ok]) for k in keys},
        **({"non_finite_pairs": non_finite} if non_finite else {}),
        "failures": [{"pred": r["pred"], "gt": r["gt"], "error": r["error"]} for r in records if r["error"]],
        "unmatched_pred": [str(p) for p in unmatched_pred],
        "num_points": options.num_points,
        "seed": options.seed,
        "threshold": options.threshold,
    }
    if options.uv:
        summary["uv_backend"] = options.uv_backend
        summary["pred_islands"], summary["gt_islands"] = options.pred_islands, options.gt_islands
        summary["warnings"] = [w for r in records for w in r.get("warnings", [])]
    if options.clean:
        from sato_jax.eval.clean import FILTERS

        summary["clean_filters"] = list(FILTERS)
    return summary


def format_table(records: list[dict], summary: dict, uv: bool) -> str:
    """Human-readable table: one row per pair, then the means."""
    cols = ["nc", "cd", "hd", "f1"] + (
        ["l2_stretch", "area_distortion", "angle_distortion", "sym_dirichlet"] if uv else []
    )
    short = {
        "l2_stretch": "stretch",
        "area_distortion": "area",
        "angle_distortion": "angle",
        "sym_dirichlet": "dirichlet",
    }
    names = [pathlib.Path(r["pred"] or r["gt"]).name for r in records]
    width = max([len(n) for n in names] + [4])
    header = f"{'pred':<{width}}  " + "  ".join(f"{short.get(c, c):>9}" for c in cols)
    lines = [header, "-" * len(header)]

    def fmt(v):
        return f"{v:>9.4f}" if isinstance(v, float) else f"{'-':>9}"

    for name, r in zip(names, records):
        row = f"{name:<{width}}  " + "  ".join(fmt(r[c]) for c in cols)
        lines.append(row + (f"  FAILED: {r['error']}" if r["error"] else ""))
    lines.append("-" * len(header))
    lines.append(f"{'mean':<{width}}  " + "  ".join(fmt(summary[c]) for c in cols))
    if uv:  # the ground truth's own islands through the same unwrapper, for reference
        lines.append(
            f"{'gt islands':<{width}}  " + " " * 44 + "  ".join(fmt(summary[f"gt_{c}"]) for c in cols[4:])
        )
    non_finite = summary.get("non_finite_pairs", {})
    lines.append(
        f"{summary['evaluated']}/{summary['pairs']} pairs evaluated, {summary['failed']} failed"
        + (
            f", {len(summary['unmatched_pred'])} predictions without ground truth"
            if summary["unmatched_pred"]
            else ""
        )
        + (
            "; not finite (pairs): " + ", ".join(f"{short.get(k, k)} {n}" for k, n in non_finite.items())
            if non_finite
            else ""
        )
    )
    return "\n".join(lines)
