"""A finished run's pictures again, from its JSON lines and the files it wrote — nothing sampled or
scored, so redrawing is not another scoring of the held-out split.

    python -m benchmarks.generalize.redraw --lines RUN.jsonl --workdir RUN \
        [--grid grid.png --grid-per-family 2] [--faces-plot faces.png] [--loss-plot loss.png]

``--lines``: the benchmark's stdout (its per-mesh rows, named by the scored split). ``--grid`` reads
the ground truth, the best-of-K pick and the retrieved mesh of each shown row from the OBJ files the
run wrote (``--eval-dir``, default ``WORKDIR/<split>_eval``); ``--faces-plot`` needs the lines
only; ``--loss-plot`` reads ``WORKDIR/metrics.jsonl``. The pictures are the ones the run would have
written with the same flags (the same functions draw them).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys

from benchmarks.generalize.pictures import grid_rows, write_faces_plot, write_grid
from benchmarks.generalize.splits import mesh_stem
from sato_jax.cli_help import DefaultsHelpFormatter

# What the pictures read from each scored-mesh row (benchmarks.generalize.report.mesh_rows).
ROW_KEYS = ("name", "index", "family", "gt_faces", "decoded", "model_f1", "single_f1", "retrieval_f1")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.generalize.redraw",
        description="Redraw a finished generalize run's pictures from its JSON lines and OBJ files "
        "(no sampling, no scoring).",
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("--lines", required=True, help="the run's stdout: its JSON lines")
    p.add_argument("--workdir", help="the run's workdir (for --loss-plot and the default --eval-dir)")
    p.add_argument("--eval-dir", help="the run's OBJ files (default: WORKDIR/<scored split>_eval)")
    p.add_argument("--grid", help="write the GT | ours | retrieval picture grid here (PNG)")
    p.add_argument("--grid-per-family", type=int, default=2, help="meshes per family in --grid")
    p.add_argument("--faces-plot", help="write median F1 against face count here (PNG)")
    p.add_argument("--loss-plot", help="write the training / validation loss curve here (PNG)")
    return p


def read_mesh_rows(path: pathlib.Path) -> tuple[str, list[dict]]:
    """(scored split, its per-mesh rows in order) from a run's JSON lines; ValueError naming the file
    when it holds none."""
    rows = []
    for number, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}:{number}: not a JSON line ({err.msg})") from None
        if isinstance(row, dict) and "picked_draw" in row:  # a scored mesh's row
            missing = [key for key in ROW_KEYS if key not in row]
            if missing:
                raise ValueError(f"{path}:{number}: a scored-mesh row without {', '.join(missing)}")
            rows.append(row)
    if not rows:
        raise ValueError(f"{path}: no scored-mesh rows (is it a benchmarks.generalize run's stdout?)")
    return rows[0]["name"], rows


def _meshes(eval_dir: pathlib.Path, stem: str, row: dict) -> tuple:
    """(gt, ours or None, retrieved) Meshes of one scored row, read from the run's OBJ files."""
    from sato_jax.mesh import load_mesh

    meshes = []
    for kind in ("gt", "ours", "retrieved"):
        path = eval_dir / f"{stem}_{kind}.obj"
        if kind == "ours" and not row["decoded"]:
            meshes.append(None)  # the run wrote no file for a draw that did not decode
        elif not path.is_file():
            raise FileNotFoundError(f"{path}: missing (written elsewhere with --out? give --eval-dir)")
        else:
            meshes.append(load_mesh(path))
    return tuple(meshes)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if not (args.grid or args.faces_plot or args.loss_plot):
        parser.error("nothing to draw: give --grid, --faces-plot and/or --loss-plot")
    if (args.loss_plot or (args.grid and not args.eval_dir)) and not args.workdir:
        parser.error("--loss-plot and --grid (without --eval-dir) read the run's --workdir")
    if args.grid_per_family < 1:
        parser.error("--grid-per-family must be >= 1")
    try:
        split, rows = read_mesh_rows(pathlib.Path(args.lines))
    except (OSError, ValueError) as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.grid:
        eval_dir = pathlib.Path(args.eval_dir or pathlib.Path(args.workdir) / f"{split}_eval")
        # a row's index is its mesh's place in the split (a split's ids are contiguous:
        # ParametricSource.splits), the number prepare_split put in the file names
        stems = [mesh_stem(r["index"], r["family"]) for r in rows]
        try:
            shown = grid_rows(
                rows, stems, lambda n: _meshes(eval_dir, stems[n], rows[n]), args.grid_per_family
            )
        except FileNotFoundError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        write_grid(args.grid, shown)
    if args.faces_plot:
        families = list(dict.fromkeys(r["family"] for r in rows))
        write_faces_plot(args.faces_plot, rows, families, split)
    if args.loss_plot:
        from sato_jax.eval import pictures

        try:
            figure = pictures.loss_curve(args.workdir)
        except (OSError, ValueError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        pictures.save_png(figure, args.loss_plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
