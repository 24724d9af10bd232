"""Evaluate one pred/gt pair into a flat record, and summarize records (used by `sato_jax.evaluate`).

A record has the keys `pred, gt, nc, cd, hd, f1`, with `--uv` also `l2_stretch, area_distortion,
angle_distortion, sym_dirichlet, uv_islands, uv_charts` of the prediction and the same metrics of
the ground truth's own islands prefixed `gt_`, and `error` (None, or why the pair failed; then the
metrics that could not be computed are None). A bad or missing prediction is a failed record,
never an exception.
"""

from __future__ import annotations

import dataclasses
import pathlib

import numpy as np

from sato_jax.eval.distortion import METRIC_NAMES
from sato_jax.eval.metrics import DEFAULT_F1_THRESHOLD, DEFAULT_NUM_POINTS, mesh_metrics
from sato_jax.eval.unwrap import unwrap, unwrap_distortion, write_uv_obj
from sato_jax.mesh import Mesh, MeshLoadError, load_mesh
from sato_jax.mesh.obj import obj_group_islands

GEOMETRY_KEYS = ("nc", "cd", "hd", "f1")
UV_KEYS = METRIC_NAMES + ("uv_islands", "uv_charts")
GT_UV_KEYS = tuple(f"gt_{k}" for k in UV_KEYS)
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
    islands: str = "vt"  # where island ids come from: "vt" (load_mesh) or "groups" (OBJ g/o lines)


ISLAND_SOURCES = ("vt", "groups")


def load_with_islands(path: pathlib.Path, islands: str) -> Mesh:
    """load_mesh, with face_island taken from the OBJ's g/o groups when islands == "groups"."""
    mesh = load_mesh(path)
    if islands == "vt":
        return mesh
    if islands != "groups":
        raise ValueError(f"unknown island source {islands!r}; choose from {ISLAND_SOURCES}")
    if path.suffix.lower() != ".obj":
        raise MeshLoadError(path, "island ids from groups need an OBJ file")
    return dataclasses.replace(mesh, face_island=obj_group_islands(path, mesh.num_faces))


def _uv_record(mesh: Mesh, options: EvalOptions, out_path: pathlib.Path | None) -> dict:
    layout = unwrap(mesh, options.uv_backend)
    if out_path is not None:
        write_uv_obj(out_path, mesh.vertices, layout)
    got = unwrap_distortion(mesh, layout).as_dict()
    record = {name: got[name] for name in METRIC_NAMES}
    record.update(uv_islands=layout.num_islands, uv_charts=layout.num_charts)
    return record


def empty_record(pred: pathlib.Path | None, gt: pathlib.Path, options: EvalOptions) -> dict:
    keys = GEOMETRY_KEYS + ((UV_KEYS + GT_UV_KEYS) if options.uv else ())
    return {"pred": None if pred is None else str(pred), "gt": str(gt), **dict.fromkeys(keys), "error": None}


def evaluate_pair(
    pred_path: pathlib.Path | None, gt_path: pathlib.Path, options: EvalOptions
) -> tuple[dict, Mesh | None, Mesh | None]:
    """Record for one pair plus the loaded (pred, gt) meshes (None where loading failed)."""
    record = empty_record(pred_path, gt_path, options)
    pred = gt = None
    stage = "gt"
    try:
        gt = load_with_islands(gt_path, options.islands)
        if pred_path is None:
            raise ValueError(f"no prediction named {gt_path.stem}.* in the pred directory")
        stage = "pred"
        pred = load_with_islands(pred_path, options.islands)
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


def _finite_mean(values: list) -> float | None:
    arr = np.array([v for v in values if v is not None], dtype=np.float64)
    return float(arr.mean()) if len(arr) else None


def summarize(records: list[dict], unmatched_pred: list[pathlib.Path], options: EvalOptions) -> dict:
    """The final `"summary": true` object: counts, failures and the means over successful pairs.

    A failed pair (bad, empty or missing prediction, unreadable gt) is excluded from the means and
    counted in `failed`; `evaluated` pairs are the ones the means cover.
    """
    ok = [r for r in records if r["error"] is None]
    keys = GEOMETRY_KEYS + ((UV_KEYS + GT_UV_KEYS) if options.uv else ())
    summary = {
        "summary": True,
        "pairs": len(records),
        "evaluated": len(ok),
        "failed": len(records) - len(ok),
        **{k: _finite_mean([r[k] for r in ok]) for k in keys},
        "failures": [{"pred": r["pred"], "gt": r["gt"], "error": r["error"]} for r in records if r["error"]],
        "unmatched_pred": [str(p) for p in unmatched_pred],
        "num_points": options.num_points,
        "seed": options.seed,
        "threshold": options.threshold,
    }
    if options.uv:
        summary["uv_backend"] = options.uv_backend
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
    lines.append(
        f"{summary['evaluated']}/{summary['pairs']} pairs evaluated, {summary['failed']} failed"
        + (
            f", {len(summary['unmatched_pred'])} predictions without ground truth"
            if summary["unmatched_pred"]
            else ""
        )
    )
    return "\n".join(lines)
