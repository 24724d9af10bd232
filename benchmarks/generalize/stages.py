"""The benchmark's two stages after training: every choice on the validation split, then the one
scoring of the final split with those choices."""

from __future__ import annotations

import dataclasses
import time

import numpy as np

from benchmarks.generalize.draws import best_of_picks, draw_distances, sample_draws
from benchmarks.generalize.retrieval import retrieved_within, shortlists
from benchmarks.generalize.scoring import score_pairs
from benchmarks.generalize.selection import (
    select_best_of,
    select_checkpoint,
    select_sampling,
    select_shortlist,
)
from benchmarks.generalize.splits import turned_mesh
from benchmarks.jsonl import emit


@dataclasses.dataclass
class Choices:
    """What validation chose (or the command line gave), and what the final scoring reuses."""

    shortlist: int
    converged: bool | None  # None: given on the command line, not chosen
    validation_retrieval: dict | None  # {family: retrieval median F1 at the shortlist} (chosen only)
    temperature: float
    top_p: float
    step: int
    checkpoint_curve: dict | None  # {step: the validation single draw's figures} (chosen only)
    best_of: int
    params: object  # the chosen checkpoint's parameters
    seconds: float


@dataclasses.dataclass
class Scored:
    """The final split's one scoring: its meshes, their retrieval, the model's draws and the metrics."""

    split: str
    items: list  # [dict(id, family, stem, gt, rotation, retrieved_id, retrieved_rotation, retrieval_chamfer)]
    retrieved: list  # [Mesh] per item
    ours: list  # [Mesh | None] per item: its best-of-K pick
    single: list  # [Mesh | None] per item: its draw 0 (the single-draw score)
    result: object  # the sampler's result; row c * N + n is draw c of item n
    distances: np.ndarray  # [N, K] Chamfer distance of each draw to its input cloud
    picks: np.ndarray  # [N] int: the best-of-K draw
    scores: dict  # {("self" | "retrieval" | "ours" | "single", n): metrics}
    retrieval_seconds: float
    score_seconds: float


def choose_on_validation(cfg, newest_params, steps, source, validation, retrieval, args, run) -> Choices:
    """Every choice not given on the command line, on the validation split (``validation``: its
    meshes and clouds; ``retrieval``: keys, bank, the jitted coarse pass), then the ``selection`` row."""
    from sato_jax.generate import quiet_checkpoint_io
    from sato_jax.sampling.checkpoint import load_params_for_inference

    t0 = time.perf_counter()
    val, val_points = validation
    keys, bank, coarse_run = retrieval
    shortlist, converged, val_retrieval = args.retrieval_shortlist, None, None
    if shortlist is None:
        shortlist, converged, val_retrieval = select_shortlist(
            val, val_points, keys, bank, source, args, run, coarse_run
        )
    newest = steps[-1]
    sampling_step = args.checkpoint_step or newest
    params = newest_params
    if sampling_step != newest:
        with quiet_checkpoint_io():
            params = load_params_for_inference(args.workdir, step=sampling_step)[1]
    temperature, top_p, known = args.temperature, args.top_p, None
    if temperature is None or top_p is None:
        temperature, top_p, measured = select_sampling(cfg, params, sampling_step, val, val_points, args, run)
        known = {sampling_step: measured}  # the checkpoint comparison does not sample it again
    step, checkpoint_curve = args.checkpoint_step, None
    if step is None:
        step, checkpoint_curve = select_checkpoint(
            cfg, steps, newest_params, val, val_points, temperature, top_p, args, run, known=known
        )
        if step != sampling_step:
            with quiet_checkpoint_io():
                params = load_params_for_inference(args.workdir, step=step)[1]
    best_of = args.best_of or select_best_of(cfg, params, val, val_points, temperature, top_p, args, run)
    choices = Choices(
        shortlist=shortlist,
        converged=converged,
        validation_retrieval=val_retrieval,
        temperature=temperature,
        top_p=top_p,
        step=int(step),
        checkpoint_curve=checkpoint_curve,
        best_of=best_of,
        params=params,
        seconds=time.perf_counter() - t0,
    )
    emit(
        name="selection",
        split="validation",
        retrieval_shortlist=choices.shortlist,
        shortlist_converged=choices.converged,
        temperature=choices.temperature,
        top_p=choices.top_p,
        checkpoint_step=choices.step,
        best_of=choices.best_of,
        seconds=round(choices.seconds, 1),
    )
    return choices


def score_final_split(
    cfg, source, split, prepared, choices: Choices, retrieval, args, run, out_dir
) -> Scored:
    """The one scoring of ``split`` (``prepared``: its meshes and clouds) with the choices: retrieval
    over the chosen shortlist, K draws per cloud, the best-of-K pick, every pair's metrics; the
    retrieved and picked meshes written to ``out_dir``."""
    from sato_jax.mesh import write_mesh

    final, points = prepared
    t0 = time.perf_counter()
    keys, bank, coarse_run = retrieval
    listed = shortlists(points, keys, bank, choices.shortlist, source, args.seed, run, coarse_run)
    retrieved_keys = retrieved_within(listed, choices.shortlist)
    retrieved = [turned_mesh(source, i, k) for i, k, _ in retrieved_keys]
    for h, mesh, (i, k, d) in zip(final, retrieved, retrieved_keys):
        h.update(retrieved_id=i, retrieved_rotation=90 * k, retrieval_chamfer=round(d, 6))
        write_mesh(out_dir / f"{h['stem']}_retrieved.obj", mesh, f"retrieved {source.name(i)}")
    retrieval_seconds = time.perf_counter() - t0

    best_of, count = choices.best_of, len(final)
    draws, result = sample_draws(
        cfg, choices.params, points, best_of, choices.temperature, choices.top_p, args
    )
    distances = draw_distances(draws, points, best_of, args.seed)
    picks = best_of_picks(distances, best_of)
    ours = [draws[n + int(c) * count] for n, c in enumerate(picks)]
    single = draws[:count]
    for h, mesh in zip(final, ours):
        if mesh is not None:
            write_mesh(out_dir / f"{h['stem']}_ours.obj", mesh, f"generated from the cloud of {h['stem']}")
    pairs = {}
    for n, h in enumerate(final):
        pairs[("self", n)] = (h["gt"], h["gt"])
        pairs[("retrieval", n)] = (retrieved[n], h["gt"])
        pairs[("ours", n)] = (ours[n], h["gt"])
        if picks[n] != 0:  # draw 0 is the kept one otherwise: scored once
            pairs[("single", n)] = (single[n], h["gt"])
    t0 = time.perf_counter()
    scores = score_pairs(pairs, (args.eval_points, args.f1_points), args.seed, run)
    return Scored(
        split=split,
        items=final,
        retrieved=retrieved,
        ours=ours,
        single=single,
        result=result,
        distances=distances,
        picks=picks,
        scores=scores,
        retrieval_seconds=retrieval_seconds,
        score_seconds=time.perf_counter() - t0,
    )
