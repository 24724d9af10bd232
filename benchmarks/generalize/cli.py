"""``python -m benchmarks.generalize``: the arguments, the trainer run, and the run's stages in order
(module docstring of :mod:`benchmarks.generalize`)."""

from __future__ import annotations

import argparse
import pathlib
import sys
import time

from benchmarks.generalize import report
from benchmarks.generalize.pictures import grid_rows, write_checkpoint_plot, write_faces_plot, write_grid
from benchmarks.generalize.retrieval import coarse_chamfer_chunks, retrieval_bank
from benchmarks.generalize.scoring import worker_pool
from benchmarks.generalize.splits import check_split, prepare_split
from benchmarks.generalize.stages import choose_on_validation, score_final_split
from benchmarks.jsonl import emit
from benchmarks.trainer_run import add_hugepage_flag, run_trainer
from sato_jax.cli_help import DefaultsHelpFormatter


def _floats(text: str) -> list[float]:
    return [float(v) for v in text.split(",") if v.strip()]


def _ints(text: str) -> list[int]:
    return [int(v) for v in text.split(",") if v.strip()]


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.generalize",
        description="Train on parametric families, choose sampling / checkpoint / K / retrieval shortlist "
        "on the validation split, generate the held-out meshes from their point clouds once and score "
        "them against a Chamfer-retrieval baseline.",
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("--config", default="configs/generalize.yaml", help="training config")
    p.add_argument("--workdir", default="runs/generalize", help="training workdir (checkpoints, metrics)")
    p.add_argument("--skip-train", action="store_true", help="reuse the trained --workdir, do not train")
    p.add_argument(
        "--train-minutes",
        type=float,
        default=60.0,
        help="wall-clock cap on training: past it the trainer is told to save and stop (SIGTERM)",
    )
    p.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="config override passed to the trainer (repeatable), e.g. --set train.steps=50",
    )
    p.add_argument(
        "--out",
        default=None,
        help="folder for GT / generated / retrieved OBJ files (default: WORKDIR/<final split>_eval)",
    )
    p.add_argument(
        "--final-split",
        choices=("heldout", "validation"),
        default="heldout",
        help="the split scored once at the end with the chosen settings; 'validation' leaves held-out "
        "untouched (for exploring a recipe)",
    )
    fixed = p.add_argument_group(
        "settings (default: chosen on the validation split; a value given here is used as is)"
    )
    fixed.add_argument("--temperature", type=float, default=None, help="sampling temperature (paper: 0.5)")
    fixed.add_argument("--top-p", type=float, default=None, help="nucleus sampling mass (1 = off)")
    fixed.add_argument(
        "--best-of",
        type=int,
        default=None,
        metavar="K",
        help="draws per cloud; 'ours' is the one whose surface is nearest to the input cloud "
        "(Chamfer; reads only the input, as retrieval does over its whole bank). Draw 0 alone is "
        "the single-draw score",
    )
    fixed.add_argument("--checkpoint-step", type=int, default=None, help="checkpoint step to sample from")
    fixed.add_argument(
        "--retrieval-shortlist",
        type=int,
        default=None,
        help="coarse-pass candidates rescored with exact Chamfer",
    )
    select = p.add_argument_group("what the validation split chooses among")
    select.add_argument(
        "--select-temperatures", type=_floats, default=[0.2, 0.35, 0.5, 0.7], help="comma list"
    )
    select.add_argument(
        "--select-top-p", type=_floats, default=[1.0, 0.9], help="comma list (x temperatures)"
    )
    select.add_argument("--select-best-of", type=_ints, default=[1, 2, 4, 8], help="comma list of K")
    select.add_argument(
        "--select-checkpoints",
        type=int,
        default=4,
        help="newest kept checkpoints compared (1: the newest only; configs/generalize.yaml keeps 4) — "
        "also the points of --checkpoint-plot",
    )
    select.add_argument(
        "--select-shortlists",
        type=_ints,
        default=[32, 64, 128, 256, 512, 1024],
        help="comma list, increasing",
    )
    select.add_argument(
        "--shortlist-tolerance",
        type=float,
        default=0.005,
        help="the chosen shortlist is the smallest whose median F1 every larger one matches within this",
    )
    select.add_argument(
        "--select-f1-points",
        type=int,
        default=300_000,
        help="F1 samples per mesh when comparing sampling settings, checkpoints and K (the shortlist "
        "curve uses --f1-points: it decides at 0.005)",
    )
    select.add_argument(
        "--select-eval-points", type=int, default=20_000, help="CD/HD/NC samples per mesh during selection"
    )
    p.add_argument(
        "--seed", type=int, default=0, help="seed of rotations, condition points, sampler, metrics"
    )
    p.add_argument(
        "--eval-points", type=int, default=100_000, help="surface samples per mesh for CD/HD/NC (paper: 100K)"
    )
    p.add_argument(
        "--f1-points",
        type=int,
        default=1_000_000,
        help="surface samples per mesh for F1 at 0.003 (own, denser samples: at 100K identical meshes score ~0.8)",
    )
    p.add_argument(
        "--bootstrap-resamples",
        type=int,
        default=2000,
        help="paired resamples of the scored meshes (90 %% CIs)",
    )
    p.add_argument("--workers", type=int, default=2, help="processes scoring meshes in parallel")
    p.add_argument("--grid", default=None, help="write the GT | ours | retrieval picture grid here (PNG)")
    p.add_argument("--grid-per-family", type=int, default=2, help="meshes per family in --grid")
    p.add_argument("--loss-plot", default=None, help="write the train / validation loss curve here (PNG)")
    p.add_argument(
        "--faces-plot", default=None, help="write median F1 against face count, per family, here (PNG)"
    )
    p.add_argument(
        "--checkpoint-plot",
        default=None,
        help="write per family, against the compared checkpoints, the validation single draw's median "
        "F1 (retrieval's validation median dashed), median vertex error and triangle-count match here "
        "(PNG; needs the checkpoint comparison, i.e. no --checkpoint-step)",
    )
    p.add_argument("--chunk-tokens", type=int, default=128, help="sampler tokens per jitted chunk")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_hugepage_flag(p, "the trainer")
    return p


def check_args(parser, args) -> None:
    """One-line parser errors for values no stage could use."""
    counts = [args.eval_points, args.f1_points, args.workers, args.select_f1_points, args.select_eval_points]
    counts += [args.bootstrap_resamples, args.select_checkpoints]
    if min(counts) < 1 or args.train_minutes <= 0:
        parser.error(
            "--eval-points, --f1-points, --workers, --select-*-points, --select-checkpoints, "
            "--bootstrap-resamples must be >= 1 and --train-minutes > 0"
        )
    for name in ("select_temperatures", "select_top_p", "select_best_of", "select_shortlists"):
        if not getattr(args, name):
            parser.error(f"--{name.replace('_', '-')} needs at least one value")
    if min(args.select_best_of) < 1 or (args.best_of is not None and args.best_of < 1):
        parser.error("best-of K must be >= 1")
    if args.checkpoint_plot and args.checkpoint_step is not None:
        parser.error("--checkpoint-plot draws the checkpoint comparison, which --checkpoint-step skips")
    if min(args.select_shortlists) < 1 or (
        args.retrieval_shortlist is not None and args.retrieval_shortlist < 1
    ):
        parser.error("retrieval shortlists must be >= 1")
    if args.select_shortlists != sorted(set(args.select_shortlists)):
        parser.error(f"--select-shortlists must increase, got {args.select_shortlists}")
    temperatures = args.select_temperatures + ([args.temperature] if args.temperature is not None else [])
    if min(temperatures) < 0:
        parser.error("temperatures must be >= 0")
    top_ps = args.select_top_p + ([args.top_p] if args.top_p is not None else [])
    if not all(0.0 < v <= 1.0 for v in top_ps):
        parser.error("top-p values must lie in (0, 1]")


def train(args) -> tuple[float, bool]:
    """Run the trainer under the --train-minutes cap; (seconds, stopped by the cap)."""
    return run_trainer(
        args.config,
        args.workdir,
        args.overrides,
        no_progress=args.no_progress,
        minutes=args.train_minutes,
        hugepages=args.malloc_hugepages == "on",
    )


def _error(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def load_run(args):
    """(cfg, newest params, the parametric source, kept steps) of ``--workdir``, or an exit code
    after a one-line error (no checkpoint, not parametric data, a step it does not keep, nothing to
    choose on)."""
    import orbax.checkpoint as ocp

    from sato_jax.data.sources import ParametricSource, make_source
    from sato_jax.generate import quiet_checkpoint_io
    from sato_jax.sampling.checkpoint import InferenceCheckpointError, load_params_for_inference
    from sato_jax.training import checkpointing

    try:
        with quiet_checkpoint_io():  # Orbax's warnings about optional metadata files, as generate does
            cfg, newest_params = load_params_for_inference(args.workdir)
    except InferenceCheckpointError as err:
        return _error(str(err))
    source = make_source(cfg.data)
    if not isinstance(source, ParametricSource):
        return _error(
            f"{args.workdir}: data.source is {cfg.data.source!r}; this benchmark needs 'parametric'"
        )
    steps = sorted(ocp.utils.checkpoint_steps(checkpointing.workdir_checkpoint_dir(args.workdir)))
    if args.checkpoint_step is not None and args.checkpoint_step not in steps:
        return _error(f"--checkpoint-step {args.checkpoint_step}: {args.workdir} keeps steps {steps}")
    unset = [
        flag
        for flag, value in (
            ("--temperature", args.temperature),
            ("--top-p", args.top_p),
            ("--best-of", args.best_of),
            ("--checkpoint-step", args.checkpoint_step),
            ("--retrieval-shortlist", args.retrieval_shortlist),
        )
        if value is None
    ]
    if source.cfg.num_validation == 0 and (unset or args.final_split == "validation"):
        return _error(
            f"{args.workdir}: its config has no validation split (data.parametric.num_validation: 0), so "
            f"nothing can be chosen on it: give {' '.join(unset) or 'a --final-split heldout'}, or train with "
            "--set data.parametric.num_validation=48"
        )
    return cfg, newest_params, source, steps


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    check_args(parser, args)
    started = time.perf_counter()
    train_seconds, capped = (None, False) if args.skip_train else train(args)

    import jax

    loaded = load_run(args)
    if isinstance(loaded, int):
        return loaded
    cfg, newest_params, source, steps = loaded
    split_row = check_split(source)
    emit(split_row)
    workdir = pathlib.Path(args.workdir)
    with worker_pool(args.workers) as run:
        keys, bank = retrieval_bank(source, args.seed)
        retrieval = (keys, bank, jax.jit(coarse_chamfer_chunks))  # the coarse pass compiled once
        validation = (None, None)
        if source.cfg.num_validation:
            validation = prepare_split(
                source, "validation", workdir / "validation_eval", cfg.data.num_points, args.seed
            )
        choices = choose_on_validation(cfg, newest_params, steps, source, validation, retrieval, args, run)
        split = args.final_split
        out_dir = pathlib.Path(args.out or workdir / f"{split}_eval")
        if split == "validation":
            prepared = validation
        else:
            prepared = prepare_split(source, split, out_dir, cfg.data.num_points, args.seed)
        scored = score_final_split(cfg, source, split, prepared, choices, retrieval, args, run, out_dir)

    rows = report.mesh_rows(scored)
    for row in rows:
        emit(row)
    family_rows = report.family_rows(rows, scored.ours)
    for row in family_rows.values():
        emit(row)
    summary = report.summary(
        rows,
        family_rows,
        scored,
        choices,
        args,
        split_row,
        source,
        len(keys),
        train=(train_seconds, capped),
        started=started,
    )
    if args.grid:
        items = scored.items
        write_grid(
            args.grid,
            grid_rows(
                rows,
                [h["stem"] for h in items],
                lambda n: (items[n]["gt"], scored.ours[n], scored.retrieved[n]),
                args.grid_per_family,
            ),
        )
    if args.faces_plot:
        write_faces_plot(args.faces_plot, rows, list(family_rows), split)
    if args.checkpoint_plot:  # check_args refused it with --checkpoint-step: the curve was measured
        curve, retrieval_levels = choices.checkpoint_curve, choices.validation_retrieval
        write_checkpoint_plot(
            args.checkpoint_plot, curve, retrieval_levels, choices.temperature, choices.top_p
        )
    if args.loss_plot:
        from sato_jax.eval import pictures

        pictures.save_png(pictures.loss_curve(args.workdir), args.loss_plot)
    emit(summary)
    return 0
