"""Compare predicted meshes with ground truth the way the paper does (Sec. 5.1/5.2, SPEC §7).

    python -m sato_jax.evaluate --pred PRED --gt GT [--uv] [--json] [--sheet PNG]

PRED and GT are two mesh files, or two directories whose meshes are paired by file stem
(gt/chair.obj with pred/chair.obj). Geometry: NC, CD, HD, F1@0.003 from 100K seeded samples per
mesh after SPEC §2.1 normalization. `--uv` adds the prediction's UV distortion (its islands
unwrapped one chart each) and the same for the ground truth's islands (`gt_` keys); each side's
island source is chosen on its own (`--pred-islands`, `--gt-islands`, `--islands` for both) and
reported. `--clean` runs the PyMeshLab clean-up first. Bad, empty or missing predictions are
reported and counted as failures; they never stop the run. Exit status: 0 when at least one pair
was evaluated, 2 for bad arguments or when none was (the error line says why).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys

from tqdm import tqdm

from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.eval.metrics import DEFAULT_F1_THRESHOLD, DEFAULT_NUM_POINTS
from sato_jax.eval.pairing import pair_paths
from sato_jax.eval.report import ISLAND_SOURCES, EvalOptions, evaluate_pair, format_table, summarize
from sato_jax.eval.unwrap import BACKENDS
from sato_jax.mesh import output_path_problem


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m sato_jax.evaluate",
        description=__doc__.split("\n\n")[0],
        formatter_class=DefaultsHelpFormatter,
    )
    parser.add_argument("--pred", required=True, help="predicted mesh file, or a directory of them")
    parser.add_argument(
        "--gt", required=True, help="ground-truth mesh file, or a directory (paired by file stem)"
    )
    parser.add_argument(
        "--json", action="store_true", help="print one JSON object per pair, then a summary object"
    )
    parser.add_argument("--points", type=int, default=DEFAULT_NUM_POINTS, help="surface samples per mesh")
    parser.add_argument(
        "--seed", type=int, default=0, help="sampling seed (pred and gt get independent streams)"
    )
    parser.add_argument("--threshold", type=float, default=DEFAULT_F1_THRESHOLD, help="F1 distance threshold")
    parser.add_argument(
        "--same-samples",
        action="store_true",
        help="draw pred and gt samples from the same stream (a mesh vs itself then gives CD = 0; "
        "the paper's protocol uses independent samples)",
    )
    parser.add_argument("--uv", action="store_true", help="also unwrap the islands and report UV distortion")
    parser.add_argument(
        "--uv-backend",
        default="lscm",
        choices=BACKENDS + ("auto",),
        help="unwrapper: lscm (one conformal chart per island), xatlas (may cut islands further), "
        "bpy (Blender angle-based, when installed), auto (bpy if importable, else lscm)",
    )
    island_help = (
        "auto (the file's island ids: OBJ g island_K / GLB _ISLAND / PLY island, else its UV "
        "connectivity, else one island with a warning), ids, uv (faces joined by edges sharing "
        "texture coordinates; vt is the old name), groups (the OBJ's g/o lines) or one"
    )
    parser.add_argument(
        "--islands", default=None, choices=ISLAND_SOURCES, help=f"island source of both sides: {island_help}"
    )
    parser.add_argument(
        "--pred-islands", default=None, choices=ISLAND_SOURCES, help="island source of the predictions"
    )
    parser.add_argument(
        "--gt-islands", default=None, choices=ISLAND_SOURCES, help="island source of the ground truth"
    )
    parser.add_argument(
        "--clean",
        action="store_true",
        help="PyMeshLab clean-up of both meshes before the metrics (duplicate vertices/faces, "
        "zero-area faces, non-manifold edges, unreferenced vertices; see docs/evaluation.md)",
    )
    parser.add_argument(
        "--uv-out", type=pathlib.Path, help="with --uv: write each prediction's unwrap as DIR/<name>_uv.obj"
    )
    parser.add_argument("--sheet", type=pathlib.Path, help="write a pred | gt contact sheet PNG here")
    parser.add_argument(
        "--sheet-max", type=int, default=16, help="pairs shown on the contact sheet (the first N)"
    )
    return parser


def strict_record(record: dict) -> dict:
    """The record with every NaN/inf metric as None and their names in `null_reason` (JSON has no
    NaN: the lines are written with allow_nan=False)."""
    bad = [k for k, v in record.items() if isinstance(v, float) and not math.isfinite(v)]
    if not bad:
        return record
    return {
        **{k: (None if k in bad else v) for k, v in record.items()},
        "null_reason": f"{', '.join(bad)}: not finite",
    }


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.points < 1:
        parser.error(f"--points must be >= 1, got {args.points}")
    if args.seed < 0:  # NumPy's seed sequences take non-negative integers only
        parser.error(f"--seed must be >= 0, got {args.seed}")
    if not args.threshold > 0:
        parser.error(f"--threshold must be > 0, got {args.threshold}")
    if args.sheet_max < 1:
        parser.error(f"--sheet-max must be >= 1, got {args.sheet_max}")
    if args.uv_out is not None and not args.uv:
        parser.error("--uv-out writes the --uv unwraps: add --uv")
    for flag, path, kind in (
        ("--sheet", args.sheet, dict(suffix=".png")),
        ("--uv-out", args.uv_out, dict(directory=True)),
    ):
        problem = None if path is None else output_path_problem(path, **kind)
        if problem:  # said before any pair is evaluated
            parser.error(f"{flag} {path}: {problem}")
    try:
        pairing = pair_paths(args.pred, args.gt)
    except (FileNotFoundError, ValueError) as err:
        parser.error(str(err))
    options = EvalOptions(
        num_points=args.points,
        seed=args.seed,
        threshold=args.threshold,
        same_samples=args.same_samples,
        uv=args.uv,
        uv_backend=args.uv_backend,
        uv_out=args.uv_out,
        pred_islands=args.pred_islands or args.islands or "auto",
        gt_islands=args.gt_islands or args.islands or "auto",
        clean=args.clean,
    )
    records, sheet_rows = [], []
    for pred_path, gt_path in tqdm(
        pairing.pairs, desc="evaluate", unit="pair", disable=not sys.stderr.isatty(), file=sys.stderr
    ):
        record, pred, gt = evaluate_pair(pred_path, gt_path, options)
        records.append(record)  # raw values: the means and the table keep an inf as inf
        if args.json:
            print(json.dumps(strict_record(record), allow_nan=False), flush=True)
        if args.sheet is not None and len(sheet_rows) < args.sheet_max:
            name = gt_path.stem
            label = (
                f"{name} FAILED" if record["error"] else f"{name} CD {record['cd']:.4f} F1 {record['f1']:.3f}"
            )
            sheet_rows.append((pred, gt, label))
    summary = summarize(records, pairing.unmatched_pred, options)
    if args.json:
        print(json.dumps(strict_record(summary), allow_nan=False), flush=True)
    else:
        print(format_table(records, summary, args.uv))
    if args.sheet is not None and sheet_rows:
        from sato_jax.eval.pictures import contact_sheet, save_png  # matplotlib only when asked

        save_png(contact_sheet(sheet_rows), args.sheet)
        print(f"contact sheet: {args.sheet}", file=sys.stderr)
    if records and summary["evaluated"] == 0:  # nothing to report a mean of: not a success
        print(
            f"error: 0 of {len(records)} pairs evaluated; first failure: {records[0]['error']}",
            file=sys.stderr,
        )
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
