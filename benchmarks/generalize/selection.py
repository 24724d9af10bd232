"""Every choice of the benchmark, made on the validation split (``select_*`` rows): the retrieval
shortlist, the sampling temperature and top-p, the checkpoint, K of best-of-K."""

from __future__ import annotations

import time

from benchmarks.generalize.draws import best_of_picks, draw_distances, sample_draws
from benchmarks.generalize.retrieval import retrieved_within, shortlists
from benchmarks.generalize.scoring import (
    by_family,
    decoded_fraction_of,
    fraction,
    median_or_none,
    same_triangle_count,
    score_pairs,
    vertex_error_cells,
)
from benchmarks.generalize.splits import turned_mesh
from benchmarks.jsonl import emit


def select_shortlist(val, val_points, keys, bank, source, args, run, coarse_run) -> tuple[int, bool, dict]:
    """(shortlist, converged, {family: retrieval median F1 at it}): the smallest listed shortlist
    whose retrieval median F1 on validation every larger listed one matches within
    ``--shortlist-tolerance`` (scored at ``--f1-points``); one row per size. ``converged`` is False
    when that is the widest listed (nothing wider was measured, so the curve was not seen to
    flatten)."""
    listed = shortlists(
        val_points, keys, bank, args.select_shortlists[-1], source, args.seed, run, coarse_run
    )
    picks = {size: retrieved_within(listed, size) for size in args.select_shortlists}
    pairs = {}
    for size in args.select_shortlists:
        for n, (i, k, _) in enumerate(picks[size]):
            pairs.setdefault((n, i, k), (turned_mesh(source, i, k), val[n]["gt"]))
    scores = score_pairs(pairs, (args.eval_points, args.f1_points), args.seed, run)
    f1 = {size: [scores[(n, i, k)]["f1"] for n, (i, k, _) in enumerate(picks[size])] for size in picks}
    medians = {size: median_or_none(values) for size, values in f1.items()}
    family_medians = {size: by_family(val, values) for size, values in f1.items()}
    sizes = args.select_shortlists
    chosen = next(
        s
        for j, s in enumerate(sizes)
        if all(abs(medians[t] - medians[s]) <= args.shortlist_tolerance for t in sizes[j:])
    )
    for size in sizes:
        changed = sum(a[:2] != b[:2] for a, b in zip(picks[size], picks[sizes[-1]]))
        emit(
            name="select_shortlist",
            shortlist=size,
            validation_retrieval_median_f1=medians[size],
            validation_family_retrieval_median_f1=family_medians[size],
            picks_unlike_widest=changed,
            chosen=size == chosen,
        )
    return chosen, chosen != sizes[-1], family_medians[chosen]


def _score_single_draws(cfg, params, val, val_points, temperature, top_p, args, run) -> dict:
    """One draw per validation cloud, scored: {median F1, decoded fraction, per family the median F1,
    the median vertex error in grid cells and the fraction of draws with the ground truth's triangle
    count} — the fields of the ``select_sampling`` / ``select_checkpoint`` rows."""
    meshes, _ = sample_draws(cfg, params, val_points, 1, temperature, top_p, args)
    pairs = {n: (meshes[n], v["gt"]) for n, v in enumerate(val)}
    scores = score_pairs(pairs, (args.select_eval_points, args.select_f1_points), args.seed, run)
    f1 = [scores[n]["f1"] for n in pairs]
    return dict(
        validation_single_draw_median_f1=median_or_none(f1),
        decoded_fraction=decoded_fraction_of(meshes),
        validation_family_single_draw_median_f1=by_family(val, f1),
        validation_family_vertex_error_cells=by_family(
            val, [vertex_error_cells(meshes[n], v["gt"]) for n, v in enumerate(val)]
        ),
        validation_family_same_triangle_count=by_family(
            val, [same_triangle_count(meshes[n], v["gt"]) for n, v in enumerate(val)], fraction
        ),
    )


def select_sampling(cfg, params, step, val, val_points, args, run) -> tuple[float, float, dict]:
    """(temperature, top-p, its ``_score_single_draws`` dict) of the best single-draw median F1 on
    validation (ties: the first listed)."""
    best = None
    temperatures = [args.temperature] if args.temperature is not None else args.select_temperatures
    top_ps = [args.top_p] if args.top_p is not None else args.select_top_p
    for top_p in top_ps:
        for temperature in temperatures:
            t0 = time.perf_counter()
            measured = _score_single_draws(cfg, params, val, val_points, temperature, top_p, args, run)
            emit(
                name="select_sampling",
                step=step,
                temperature=temperature,
                top_p=top_p,
                **measured,
                seconds=round(time.perf_counter() - t0, 1),
            )
            median = measured["validation_single_draw_median_f1"]
            if best is None or median > best[0]:
                best = (median, temperature, top_p, measured)
    return best[1], best[2], best[3]


def select_checkpoint(
    cfg, steps, newest_params, val, val_points, temperature, top_p, args, run, known=None
) -> int:
    """(the kept checkpoint, of the newest ``--select-checkpoints``, with the best single-draw median
    F1 on validation at the chosen sampling (ties: the newer); {step: its ``_score_single_draws``
    dict}, the curve). ``known``: {step: dict} already measured at this sampling (the sweep's), not
    sampled again."""
    from sato_jax.generate import quiet_checkpoint_io
    from sato_jax.sampling.checkpoint import load_params_for_inference

    best, curve = None, {}
    for step in sorted(steps)[::-1][: args.select_checkpoints]:
        if known and step in known:
            measured = known[step]
        else:
            if step == max(steps):
                params = newest_params
            else:
                with quiet_checkpoint_io():
                    params = load_params_for_inference(args.workdir, step=step)[1]
            measured = _score_single_draws(cfg, params, val, val_points, temperature, top_p, args, run)
        emit(name="select_checkpoint", step=int(step), temperature=temperature, top_p=top_p, **measured)
        curve[int(step)] = measured
        median = measured["validation_single_draw_median_f1"]
        if best is None or median > best[0]:
            best = (median, int(step))
    return best[1], curve


def select_best_of(cfg, params, val, val_points, temperature, top_p, args, run) -> int:
    """K of best-of-K with the best median F1 on validation (ties: the smaller K)."""
    ks = sorted(set(args.select_best_of))
    count = len(val)
    meshes, _ = sample_draws(cfg, params, val_points, ks[-1], temperature, top_p, args)
    distances = draw_distances(meshes, val_points, ks[-1], args.seed)
    picks = {k: best_of_picks(distances, k) for k in ks}
    pairs = {}
    for k in ks:
        for n, c in enumerate(picks[k]):
            pairs.setdefault((n, int(c)), (meshes[n + int(c) * count], val[n]["gt"]))
    scores = score_pairs(pairs, (args.select_eval_points, args.select_f1_points), args.seed, run)
    best = None
    for k in ks:
        median = median_or_none([scores[(n, int(c))]["f1"] for n, c in enumerate(picks[k])])
        emit(
            name="select_best_of",
            best_of=k,
            temperature=temperature,
            top_p=top_p,
            validation_median_f1=median,
            decoded_fraction=decoded_fraction_of(
                [meshes[n + int(c) * count] for n, c in enumerate(picks[k])]
            ),
        )
        if best is None or median > best[0]:
            best = (median, k)
    return best[1]
