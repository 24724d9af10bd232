"""One continuous parameter swept across its strata: where a trained model's draws stop following it.

    python -m benchmarks.generalize.sweep --workdir RUN [--family torus] [--param minor_ratio]
        [--fix major_segments=8 --fix minor_segments=5] [--draws 4] [--temperature 0.7] [--top-p 0.9]

For each of the 2K strata of ``--param`` (K = the run's ``data.parametric.strata``) one mesh of
``--family`` at the stratum's centre, every other parameter fixed (``--fix``; unfixed: integers at
the lower end of their range, continuous ones at the centre of their middle training stratum),
built and normalized as the pipeline does (no turn). Its condition cloud is sampled from the
written OBJ as ``python -m sato_jax.generate --input`` does, ``--draws`` sequences are sampled
from the checkpoint and decoded; each draw is measured against the ground truth by

* its vertex error: the median distance from each output vertex to the nearest ground-truth vertex,
  in grid cells (F1's τ is 1.5 cells; :func:`~benchmarks.generalize.scoring.vertex_error_cells`);
* its extent error: the largest difference of the two bounding boxes' sides, in cells (the
  normalization fixes the longest side, so a mis-read thickness or height shows here).

A stratum is labelled by what the splits draw from it: ``train`` (even strata), ``heldout``
(interior odd strata: the held-out and validation values lie there, never a training one) or
``unused`` (the last stratum, past the last training stratum). No held-out or validation mesh is
read; the meshes are new ones at the strata's centres.

stdout: JSON lines — one ``param_sweep`` row per stratum, then ``param_sweep_summary`` with the
median errors over the train strata and over the held-out strata.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

import numpy as np

from benchmarks.generalize.draws import sample_draws
from benchmarks.generalize.scoring import decoded_fraction_of, median_or_none, vertex_error_cells
from benchmarks.jsonl import emit
from sato_jax.cli_help import DefaultsHelpFormatter


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.generalize.sweep",
        description="Sweep one continuous parameter of a parametric family across its strata (training "
        "and held-out alike) and measure how closely a trained model's draws follow it.",
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("--workdir", required=True, help="a benchmarks.generalize training workdir")
    p.add_argument("--step", type=int, default=None, help="checkpoint step (default: the newest)")
    p.add_argument("--family", default="torus", help="parametric family (sato_jax.data.parametric)")
    p.add_argument("--param", default="minor_ratio", help="the family's continuous parameter to sweep")
    p.add_argument(
        "--fix",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="fix another parameter of the family (repeatable), e.g. --fix major_segments=8",
    )
    p.add_argument("--draws", type=int, default=4, help="sequences sampled per stratum")
    p.add_argument("--temperature", type=float, default=0.7, help="sampling temperature (run 6's choice)")
    p.add_argument("--top-p", type=float, default=0.9, help="nucleus mass (run 6's choice)")
    p.add_argument("--seed", type=int, default=0, help="seed of the condition points and the sampler")
    p.add_argument("--out", default=None, help="folder for the OBJ files (default: WORKDIR/param_sweep)")
    p.add_argument("--chunk-tokens", type=int, default=128, help="sampler tokens per jitted chunk")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


def sweep_params(family: str, param: str, fixed: dict, strata: int) -> list[tuple[int, str, dict]]:
    """[(stratum, split label, parameter vector)] for the 2·``strata`` strata of ``param``."""
    from sato_jax.data.parametric import FAMILY_PARAMS

    specs = {spec.name: spec for spec in FAMILY_PARAMS[family]}
    base = {}
    for name, spec in specs.items():
        if name in fixed:
            base[name] = int(fixed[name]) if spec.integer else float(fixed[name])
        elif spec.integer:
            base[name] = int(spec.lo)
        else:  # the centre of the training stratum nearest the middle of the range
            middle = 2 * (strata // 2)
            base[name] = spec.lo + (spec.hi - spec.lo) * (middle + 0.5) / (2 * strata)
    swept = specs[param]
    rows = []
    for stratum in range(2 * strata):
        label = "train" if stratum % 2 == 0 else "heldout" if stratum < 2 * strata - 1 else "unused"
        value = swept.lo + (swept.hi - swept.lo) * (stratum + 0.5) / (2 * strata)
        rows.append((stratum, label, {**base, param: float(value)}))
    return rows


def extent_error_cells(pred, gt) -> float | None:
    """The largest |side of pred's bounding box − gt's| in grid cells (None: nothing decoded)."""
    from sato_jax.tokenizer.vocab import GRID

    if pred is None:
        return None
    sides = np.ptp(np.asarray(pred.vertices), axis=0) - np.ptp(np.asarray(gt.vertices), axis=0)
    return round(float(np.abs(sides).max() * GRID), 3)


def _check(parser, args) -> dict:
    """The family, parameter and --fix values checked against the family's parameters: {name: value}."""
    from sato_jax.data.parametric import FAMILY_PARAMS

    if args.family not in FAMILY_PARAMS:
        parser.error(f"--family {args.family!r}: known families are {', '.join(FAMILY_PARAMS)}")
    specs = {spec.name: spec for spec in FAMILY_PARAMS[args.family]}
    continuous = [name for name, spec in specs.items() if not spec.integer]
    if args.param not in continuous:
        parser.error(
            f"--param {args.param!r}: {args.family}'s continuous parameters are {', '.join(continuous)}"
        )
    fixed = {}
    for item in args.fix:
        name, sep, value = item.partition("=")
        if not sep or name not in specs or name == args.param:
            others = [other for other in specs if other != args.param]  # the family's own order
            parser.error(f"--fix {item!r}: expected NAME=VALUE, NAME one of {', '.join(others)}")
        try:
            number = float(value)
        except ValueError:
            parser.error(f"--fix {item!r}: {value!r} is not a number")
        if specs[name].integer and not number.is_integer():
            parser.error(f"--fix {item!r}: {name} is a whole number (a segment count), not {value}")
        if not specs[name].lo <= number <= specs[name].hi:
            parser.error(f"--fix {item!r}: outside [{specs[name].lo}, {specs[name].hi}]")
        fixed[name] = number
    if args.draws < 1 or not 0 < args.top_p <= 1 or args.temperature < 0:
        parser.error("--draws must be >= 1, --top-p in (0, 1], --temperature >= 0")
    return fixed


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    fixed = _check(parser, args)

    from sato_jax.data import parametric
    from sato_jax.generate import quiet_checkpoint_io
    from sato_jax.mesh import Mesh, normalize_vertices, write_mesh
    from sato_jax.sampling.checkpoint import InferenceCheckpointError, load_params_for_inference
    from sato_jax.sampling.condition import load_condition_points

    try:
        with quiet_checkpoint_io():
            cfg, params = load_params_for_inference(args.workdir, step=args.step)
    except InferenceCheckpointError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if cfg.data.source != "parametric":
        print(f"error: {args.workdir}: data.source is {cfg.data.source!r}, not 'parametric'", file=sys.stderr)
        return 2
    strata = cfg.data.parametric.strata
    out = pathlib.Path(args.out or pathlib.Path(args.workdir) / "param_sweep")
    out.mkdir(parents=True, exist_ok=True)
    items, clouds = [], []
    for stratum, label, vector in sweep_params(args.family, args.param, fixed, strata):
        mesh = parametric.build(args.family, vector, quad=cfg.data.mode == "quad")
        gt = Mesh(normalize_vertices(mesh.vertices), mesh.faces, mesh.face_island)
        path = write_mesh(out / f"{args.family}_{args.param}_{stratum:02d}_gt.obj", gt, f"{vector}")
        items.append((stratum, label, vector, gt))
        clouds.append(load_condition_points(path, cfg.data.num_points, seed=args.seed))
    points = np.stack(clouds).astype(np.float32)
    meshes, _ = sample_draws(cfg, params, points, args.draws, args.temperature, args.top_p, args)
    count = len(items)
    by_label: dict[str, list[tuple[float | None, float | None]]] = {}
    for n, (stratum, label, vector, gt) in enumerate(items):
        draws = meshes[n::count][: args.draws]
        vertex = [vertex_error_cells(m, gt) for m in draws]
        extent = [extent_error_cells(m, gt) for m in draws]
        by_label.setdefault(label, []).append((median_or_none(vertex), median_or_none(extent)))
        emit(
            name="param_sweep",
            family=args.family,
            param=args.param,
            stratum=stratum,
            split=label,
            value=round(vector[args.param], 6),
            params=vector,
            draws=args.draws,
            decoded_fraction=decoded_fraction_of(draws),
            median_vertex_error_cells=median_or_none(vertex),
            median_extent_error_cells=median_or_none(extent),
            vertex_error_cells=vertex,
            extent_error_cells=extent,
        )
    emit(
        name="param_sweep_summary",
        family=args.family,
        param=args.param,
        strata=2 * strata,
        temperature=args.temperature,
        top_p=args.top_p,
        **{
            f"{label}_strata_median_{kind}_error_cells": median_or_none([pair[j] for pair in pairs])
            for label, pairs in by_label.items()
            for j, kind in enumerate(("vertex", "extent"))
        },
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
