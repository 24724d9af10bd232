"""Generalisation proof (issue #18): held-out parametric meshes from their point clouds vs retrieval.

    python -m benchmarks.generalize [--config configs/generalize.yaml] [--workdir runs/generalize]
                                    [--train-minutes 60] [--skip-train] [--curve]

1. Trains ``configs/generalize.yaml`` with ``python -m sato_jax.train`` (parametric families,
   :mod:`sato_jax.data.parametric`; the trainer's eval split is the held-out split, so
   ``metrics.jsonl`` holds the held-out loss curve). ``--train-minutes`` is a hard wall-clock cap:
   past it the trainer gets SIGTERM, saves a checkpoint and stops.
2. Checks the split in code: every training and held-out parameter vector obeys its strata rule,
   and reports the smallest normalized parameter distance between a held-out mesh and any training
   mesh of its family (> 0 by construction).
3. For each held-out mesh (a seeded quarter turn, normalized, written as OBJ): samples its
   condition cloud from the file the way ``python -m sato_jax.generate --input`` does, draws
   ``--best-of`` K sequences per cloud (all in one batch, cached sampler), decodes them in the
   config's mode and keeps the draw whose surface is nearest to the input cloud (Chamfer; the input
   only, as ``generate --best-of`` does). It scores that one, and draw 0 alone (the single-draw
   score), against
   the ground truth (CD, NC, HD from ``--eval-points`` samples per side; F1 at 0.003 from its own
   ``--f1-points`` samples, enough that the ground truth against itself scores ``self_f1`` >= 0.97,
   reported).
4. Retrieval baseline, same run, same input cloud: the training mesh (any of its 4 quarter turns,
   the augmentations the model trained on) nearest to the cloud by Chamfer distance, found
   coarse-to-fine (128-point Chamfer over the whole bank, then exact Chamfer with the full cloud
   on the ``--retrieval-shortlist`` best), scored like the model's output.

stdout: JSON lines — ``split_check``, one ``heldout`` row per mesh, ``family`` rows, optional
``curve`` rows (``--curve``: best-of-K and single-draw F1 at every kept checkpoint), and last ``generalize_summary``.
``--grid`` / ``--loss-plot`` write the pictures (GT | ours | retrieval, and the loss curves).
"""

from __future__ import annotations

import argparse
import multiprocessing
import os
import pathlib
import sys
import time

import numpy as np

from benchmarks.jsonl import emit
from benchmarks.trainer_run import run_trainer

COARSE_POINTS = 128


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.generalize",
        description="Train on parametric families, generate held-out meshes from their point clouds, "
        "score against a Chamfer-retrieval baseline.",
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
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
        help="folder for GT / generated / retrieved OBJ files (default: WORKDIR/heldout_eval)",
    )
    p.add_argument("--temperature", type=float, default=0.5, help="sampling temperature (paper: 0.5)")
    p.add_argument(
        "--best-of",
        type=int,
        default=8,
        metavar="K",
        help="draws per held-out cloud; 'ours' is the one whose surface is nearest to the input cloud "
        "(Chamfer; reads only the input, as retrieval does over its whole bank). Draw 0 alone is "
        "reported as the single-draw score",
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
        "--retrieval-shortlist", type=int, default=32, help="candidates rescored with exact Chamfer"
    )
    p.add_argument("--workers", type=int, default=2, help="processes scoring meshes in parallel")
    p.add_argument("--curve", action="store_true", help="also score the model at every kept checkpoint")
    p.add_argument("--grid", default=None, help="write the GT | ours | retrieval picture grid here (PNG)")
    p.add_argument("--grid-per-family", type=int, default=2, help="held-out meshes per family in --grid")
    p.add_argument("--loss-plot", default=None, help="write the train / held-out loss curve here (PNG)")
    p.add_argument("--chunk-tokens", type=int, default=128, help="sampler tokens per jitted chunk")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    return p


# ----------------------------------------------------------------------------- training
def train(args) -> tuple[float, bool]:
    """Run the trainer under the --train-minutes cap; (seconds, stopped by the cap)."""
    return run_trainer(
        args.config, args.workdir, args.overrides, no_progress=args.no_progress, minutes=args.train_minutes
    )


# ----------------------------------------------------------------------------- split check
def check_split(source) -> dict:
    """Verify the strata rule on every item; the smallest held-out ↔ train parameter distance."""
    from sato_jax.data import parametric

    cfg = source.cfg
    splits = source.splits()
    train_ids, heldout_ids = splits["train"], splits["eval"]
    by_family: dict[str, list[dict]] = {}
    for i in train_ids:
        family, params = source.params(int(i))
        parametric.check_split(family, params, "train", cfg.strata)
        by_family.setdefault(family, []).append(params)
    nearest = []
    for i in heldout_ids:
        family, params = source.params(int(i))
        parametric.check_split(family, params, "heldout", cfg.strata)
        nearest.append(
            min(parametric.normalized_param_distance(family, params, t) for t in by_family[family])
        )
    return {
        "name": "split_check",
        "train_meshes": len(train_ids),
        "heldout_meshes": len(heldout_ids),
        "strata": 2 * cfg.strata,
        "all_train_in_train_strata": True,
        "all_heldout_in_heldout_strata": True,
        "min_heldout_train_param_distance": round(float(min(nearest)), 5) if nearest else None,
        "median_heldout_train_param_distance": round(float(np.median(nearest)), 5) if nearest else None,
        "bound": round(1 / (8 * cfg.strata), 5),
    }


# ----------------------------------------------------------------------------- retrieval
def retrieval_bank(source, seed: int):
    """[(source id, quarter turns)], (B, COARSE_POINTS, 3) float32 samples of every training mesh
    in each of its 4 quarter turns, normalized like the pipeline."""
    from sato_jax.data.pipeline import rotate_z
    from sato_jax.mesh import normalize_vertices, sample_surface

    keys, samples = [], []
    rng = np.random.default_rng([seed, 7])
    for i in source.splits()["train"]:
        mesh = source.load(int(i))
        for k in range(4):
            v = normalize_vertices(rotate_z(mesh.vertices, k))
            samples.append(sample_surface(v, mesh.faces, COARSE_POINTS, rng)[0].astype(np.float32))
            keys.append((int(i), k))
    return keys, np.stack(samples)


def _coarse_chamfer_chunks(q, bank_chunks):
    """(Q, 3), (N, C, P, 3) → (N*C,) symmetric mean nearest-neighbour distances (jitted below)."""
    import jax
    import jax.numpy as jnp

    def one_chunk(c):
        # |q|² + |c|² - 2q·c in float32: ~50x faster here than differences, but it cancels for
        # near-identical clouds (absolute error ~3e-4). Fine for a shortlist: the exact float64
        # KD-tree Chamfer decides among the shortlisted candidates.
        d2 = (
            (q * q).sum(-1)[None, :, None] + (c * c).sum(-1)[:, None, :] - 2 * jnp.einsum("qd,bpd->bqp", q, c)
        )
        d = jnp.sqrt(jnp.maximum(d2, 0.0))
        return (d.min(2).mean(1) + d.min(1).mean(1)) / 2

    return jax.lax.map(one_chunk, bank_chunks).reshape(-1)


def coarse_chamfer(query: np.ndarray, bank: np.ndarray, run=None, chunk: int = 1024) -> np.ndarray:
    """Symmetric mean nearest-neighbour distance of query (Q, 3) to every bank cloud (B, P, 3): (B,).

    Jitted (XLA fuses the pairwise distances into the two min-reductions); the bank is padded to a multiple of ``chunk`` and mapped chunk by chunk. ``run``:
    ``jax.jit(_coarse_chamfer_chunks)``, built once by the caller so that it compiles once.
    """
    import jax
    import jax.numpy as jnp

    run = run or jax.jit(_coarse_chamfer_chunks)
    pad = -len(bank) % chunk
    padded = np.concatenate([bank, np.repeat(bank[:1], pad, axis=0)]) if pad else bank
    chunks = jnp.asarray(padded, jnp.float32).reshape(-1, chunk, *bank.shape[1:])
    return np.asarray(run(jnp.asarray(query, jnp.float32), chunks))[: len(bank)]


def retrieve(cloud_xyz: np.ndarray, keys, bank, source, shortlist: int, seed: int, coarse_run=None):
    """(source id, quarter turns, exact Chamfer) of the bank entry nearest to ``cloud_xyz`` (P, 3)."""
    from sato_jax.data.pipeline import rotate_z
    from sato_jax.mesh import chamfer_distance, normalize_vertices, sample_surface

    coarse = coarse_chamfer(cloud_xyz[:COARSE_POINTS], bank, coarse_run)
    best = None
    rng = np.random.default_rng([seed, 11])
    for j in np.argsort(coarse, kind="stable")[:shortlist]:
        i, k = keys[j]
        mesh = source.load(i)
        v = normalize_vertices(rotate_z(mesh.vertices, k))
        d = chamfer_distance(cloud_xyz, sample_surface(v, mesh.faces, 4 * len(cloud_xyz), rng)[0])
        if best is None or d < best[2]:
            best = (i, k, d)
    return best


# ----------------------------------------------------------------------------- scoring
def _score(job):
    """(key, metrics dict or error) of one pred/gt pair; runs in a worker process."""
    from sato_jax.eval.metrics import mesh_metrics

    key, pred, gt, (num_points, f1_points), seed = job
    try:
        g = mesh_metrics(pred, gt, num_points=num_points, seed=seed, f1_points=f1_points)
        return key, {"f1": round(g.f1, 4), "cd": round(g.cd, 6), "nc": round(g.nc, 4), "hd": round(g.hd, 5)}
    except ValueError as err:  # an empty / degenerate prediction scores as a failure
        return key, {"f1": 0.0, "cd": None, "nc": None, "hd": None, "error": str(err)}


def score_all(jobs, workers: int) -> dict:
    if workers <= 1:
        return dict(map(_score, jobs))
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        return dict(pool.map(_score, jobs, chunksize=1))


def _median(values) -> float | None:
    finite = [v for v in values if v is not None and np.isfinite(v)]
    return round(float(np.median(finite)), 6) if finite else None


def generate_heldout(cfg, params, points, args):
    """--best-of K draws per cloud in one batch; row c * N + n is draw c of held-out mesh n, so draw 0
    is the row a single-draw run samples."""
    from sato_jax.sampling.sampler import Sampler

    return Sampler(cfg.model).generate(
        params,
        np.tile(points, (args.best_of, 1, 1)),
        temperature=args.temperature,
        max_tokens=cfg.model.window,
        seed=args.seed,
        uv=cfg.data.uv,
        chunk_tokens=args.chunk_tokens,
        progress=not args.no_progress,
    )


def choose_draws(meshes, points, args) -> tuple[list, list[int], np.ndarray]:
    """Per held-out cloud n: (the chosen mesh, its draw index, the draws' Chamfer distances [N, K])."""
    from sato_jax.sampling.rerank import pick_nearest

    count = len(points)
    chosen, picks, distances = [], [], np.zeros((count, args.best_of))
    for n in range(count):
        pick, distances[n] = pick_nearest(points[n, :, :3], meshes[n::count], seed=args.seed)
        chosen.append(meshes[n + pick * count])
        picks.append(pick)
    return chosen, picks, distances


def score_draws(chosen, picks, single, heldout, sample_counts, args) -> tuple[list, list]:
    """F1 / CD / NC / HD of the chosen draw and of draw 0 per held-out mesh (scored once when equal)."""
    empty = {"f1": 0.0, "cd": None, "nc": None, "hd": None, "error": "no face decoded"}
    jobs = []
    for n, h in enumerate(heldout):
        for name, mesh in (("ours", chosen[n]), ("single", single[n])):
            if mesh is not None and (name == "ours" or picks[n] != 0):
                jobs.append(((name, n), mesh, h["gt"], sample_counts, args.seed))
    scores = score_all(jobs, args.workers)
    ours = [scores.get(("ours", n), empty) for n in range(len(heldout))]
    first = [ours[n] if picks[n] == 0 else scores.get(("single", n), empty) for n in range(len(heldout))]
    return ours, first


def decode_rows(result, mode: str):
    """[Mesh | None] per row of a sampler result (None: the sequence decodes to no face)."""
    from sato_jax.tokenizer import decode

    meshes = []
    for i in range(len(result.lengths)):
        tokens = result.tokens[i, : result.lengths[i]]
        try:
            mesh = decode(tokens, mode=mode).to_mesh(repair=True)
        except ValueError:
            mesh = None
        meshes.append(mesh if mesh is not None and mesh.num_faces > 0 else None)
    return meshes


# ----------------------------------------------------------------------------- pictures
def write_grid(path, rows) -> None:
    """rows: [(title, gt Mesh, ours Mesh | None, retrieved Mesh)] → PNG, one row per held-out mesh."""
    from sato_jax.eval import pictures
    from sato_jax.mesh import Mesh

    empty = Mesh(np.zeros((0, 3)), np.zeros((0, 4), dtype=np.int64))
    panel = 260
    fig = pictures.plt.figure(
        figsize=(3 * panel / pictures.DPI, len(rows) * panel / pictures.DPI),
        dpi=pictures.DPI,
        facecolor=pictures.BACKGROUND,
    )
    for r, (title, gt, ours, retrieved) in enumerate(rows):
        for c, (mesh, label) in enumerate(
            ((gt, f"held-out GT {title}"), (ours, "ours"), (retrieved, "retrieval"))
        ):
            ax = fig.add_subplot(len(rows), 3, 3 * r + c + 1, projection="3d")
            pictures.draw_mesh(ax, mesh if mesh is not None else empty, "iso", title=label if c else title)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.98, wspace=0, hspace=0.12)
    pictures.save_png(fig, path)


# ----------------------------------------------------------------------------- main
def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if (
        min(args.eval_points, args.f1_points, args.retrieval_shortlist, args.workers, args.best_of) < 1
        or args.train_minutes <= 0
    ):
        parser.error(
            "--eval-points, --f1-points, --retrieval-shortlist, --workers, --best-of must be >= 1 "
            "and --train-minutes > 0"
        )
    train_seconds, capped = (None, False) if args.skip_train else train(args)

    import jax

    from sato_jax.data.pipeline import rotate_z
    from sato_jax.data.sources import ParametricSource, make_source
    from sato_jax.eval.pictures import read_metrics_jsonl
    from sato_jax.generate import quiet_checkpoint_io
    from sato_jax.mesh import Mesh, normalize_vertices, write_mesh
    from sato_jax.sampling.checkpoint import InferenceCheckpointError, load_params_for_inference
    from sato_jax.sampling.condition import load_condition_points
    from sato_jax.training import checkpointing

    try:
        with quiet_checkpoint_io():  # Orbax's warnings about optional metadata files, as generate does
            cfg, params = load_params_for_inference(args.workdir)
    except InferenceCheckpointError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    source = make_source(cfg.data)
    if not isinstance(source, ParametricSource):
        print(
            f"error: {args.workdir}: data.source is {cfg.data.source!r}; this benchmark needs 'parametric'",
            file=sys.stderr,
        )
        return 2
    split_row = check_split(source)
    emit(split_row)

    out_dir = pathlib.Path(args.out or os.path.join(args.workdir, "heldout_eval"))
    out_dir.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng([args.seed, 3])
    heldout, clouds = [], []
    for i in source.splits()["eval"]:
        family, _ = source.params(int(i))
        mesh = source.load(int(i))
        k = int(rng.integers(0, 4))
        gt = Mesh(normalize_vertices(rotate_z(mesh.vertices, k)), mesh.faces, mesh.face_island)
        stem = f"{int(i) - cfg.data.parametric.num_train:02d}_{family}"
        gt_path = write_mesh(
            out_dir / f"{stem}_gt.obj", gt, f"held-out {source.name(int(i))} rotated {k * 90} deg"
        )
        heldout.append(dict(id=int(i), family=family, stem=stem, gt=gt, rotation=90 * k))
        clouds.append(load_condition_points(gt_path, cfg.data.num_points, seed=args.seed))
    points = np.stack(clouds).astype(np.float32)

    t0 = time.perf_counter()
    keys, bank = retrieval_bank(source, args.seed)
    coarse_run = jax.jit(_coarse_chamfer_chunks)  # compiled once for all queries
    retrieved = []
    for h, cloud in zip(heldout, points):
        xyz = cloud[:, :3].astype(np.float64)
        i, k, d = retrieve(xyz, keys, bank, source, args.retrieval_shortlist, args.seed, coarse_run)
        mesh = source.load(i)
        retrieved.append(Mesh(normalize_vertices(rotate_z(mesh.vertices, k)), mesh.faces, mesh.face_island))
        h.update(retrieved_id=i, retrieved_rotation=90 * k, retrieval_chamfer=round(d, 6))
        write_mesh(out_dir / f"{h['stem']}_retrieved.obj", retrieved[-1], f"retrieved {source.name(i)}")
    retrieval_seconds = time.perf_counter() - t0

    result = generate_heldout(cfg, params, points, args)
    draws = decode_rows(result, cfg.data.mode)
    ours, picks, distances = choose_draws(draws, points, args)
    single = draws[: len(heldout)]
    for h, mesh in zip(heldout, ours):
        if mesh is not None:
            write_mesh(out_dir / f"{h['stem']}_ours.obj", mesh, f"generated from the cloud of {h['stem']}")

    sample_counts = (args.eval_points, args.f1_points)
    jobs = []
    for n, h in enumerate(heldout):
        jobs.append((("self", n), h["gt"], h["gt"], sample_counts, args.seed))
        jobs.append((("retrieval", n), retrieved[n], h["gt"], sample_counts, args.seed))
    t0 = time.perf_counter()
    scores = score_all(jobs, args.workers)
    ours_scores, single_scores = score_draws(ours, picks, single, heldout, sample_counts, args)
    score_seconds = time.perf_counter() - t0

    rows = []
    for n, h in enumerate(heldout):
        row_of = n + picks[n] * len(heldout)
        ret_m = scores[("retrieval", n)]
        row = {
            "name": "heldout",
            "index": n,
            "family": h["family"],
            "rotation": h["rotation"],
            "gt_faces": int(len(h["gt"].faces)),
            "decoded": ours[n] is not None,
            "pred_faces": 0 if ours[n] is None else int(ours[n].num_faces),
            "pred_tokens": int(result.lengths[row_of]),
            "ended": bool(result.ended[row_of]),
            "picked_draw": picks[n],
            "draw_chamfers": [round(float(d), 6) if np.isfinite(d) else None for d in distances[n]],
            **{f"model_{k}": v for k, v in ours_scores[n].items()},
            "single_f1": single_scores[n]["f1"],
            "single_decoded": single[n] is not None,
            **{f"retrieval_{k}": v for k, v in ret_m.items()},
            "self_f1": scores[("self", n)]["f1"],
            "retrieval_chamfer": h["retrieval_chamfer"],
        }
        rows.append(row)
        emit(row)

    families = sorted({r["family"] for r in rows}, key=[r["family"] for r in rows].index)
    for family in families:
        sub = [r for r in rows if r["family"] == family]
        emit(
            name="family",
            family=family,
            meshes=len(sub),
            model_median_f1=_median([r["model_f1"] for r in sub]),
            retrieval_median_f1=_median([r["retrieval_f1"] for r in sub]),
            single_draw_median_f1=_median([r["single_f1"] for r in sub]),
            model_median_cd=_median([r["model_cd"] for r in sub]),
            retrieval_median_cd=_median([r["retrieval_cd"] for r in sub]),
            model_median_nc=_median([r["model_nc"] for r in sub]),
            retrieval_median_nc=_median([r["retrieval_nc"] for r in sub]),
            decoded_fraction=round(float(np.mean([r["decoded"] for r in sub])), 4),
        )

    if args.curve:
        import orbax.checkpoint as ocp

        steps = sorted(ocp.utils.checkpoint_steps(checkpointing.workdir_checkpoint_dir(args.workdir)))
        for step in steps:
            if step == steps[-1]:  # the newest checkpoint is the one scored above
                curve_ours, curve_single, curve_decoded = ours_scores, single_scores, ours
            else:
                with quiet_checkpoint_io():
                    _, step_params = load_params_for_inference(args.workdir, step=step)
                step_draws = decode_rows(generate_heldout(cfg, step_params, points, args), cfg.data.mode)
                curve_decoded, step_picks, _ = choose_draws(step_draws, points, args)
                curve_ours, curve_single = score_draws(
                    curve_decoded, step_picks, step_draws[: len(heldout)], heldout, sample_counts, args
                )
            emit(
                name="curve",
                step=int(step),
                model_median_f1=_median([m["f1"] for m in curve_ours]),
                single_draw_median_f1=_median([m["f1"] for m in curve_single]),
                decoded_fraction=round(float(np.mean([m is not None for m in curve_decoded])), 4),
            )

    series = read_metrics_jsonl(os.path.join(args.workdir, "metrics.jsonl"))[0]
    eval_curve = series.get("eval_loss")
    train_curve = series.get("loss")
    model_f1, retrieval_f1 = (
        _median([r["model_f1"] for r in rows]),
        _median([r["retrieval_f1"] for r in rows]),
    )
    decoded_fraction = float(np.mean([r["decoded"] for r in rows]))
    single_f1 = _median([r["single_f1"] for r in rows])
    single_decoded = float(np.mean([r["single_decoded"] for r in rows]))
    summary = {
        "name": "generalize_summary",
        "model_median_f1": model_f1,
        "retrieval_median_f1": retrieval_f1,
        "decoded_fraction": round(decoded_fraction, 4),
        "target_met": bool(model_f1 >= retrieval_f1 + 0.05 and decoded_fraction >= 0.95),
        "best_of": args.best_of,
        "single_draw_median_f1": single_f1,
        "single_draw_mean_f1": round(float(np.mean([r["single_f1"] for r in rows])), 4),
        "single_draw_decoded_fraction": round(single_decoded, 4),
        "single_draw_target_met": bool(single_f1 >= retrieval_f1 + 0.05 and single_decoded >= 0.95),
        "model_median_cd": _median([r["model_cd"] for r in rows]),
        "retrieval_median_cd": _median([r["retrieval_cd"] for r in rows]),
        "model_median_nc": _median([r["model_nc"] for r in rows]),
        "retrieval_median_nc": _median([r["retrieval_nc"] for r in rows]),
        "model_mean_f1": round(float(np.mean([r["model_f1"] for r in rows])), 4),
        "retrieval_mean_f1": round(float(np.mean([r["retrieval_f1"] for r in rows])), 4),
        "self_f1_min": min(r["self_f1"] for r in rows),
        "heldout_meshes": len(rows),
        "families": len(families),
        "eval_points": args.eval_points,
        "f1_points": args.f1_points,
        "temperature": args.temperature,
        "generated_tokens": result.generated_tokens,
        "generation_seconds": round(result.seconds, 2),
        "tokens_per_s_batch": round(result.generated_tokens / max(result.seconds, 1e-9), 1),
        "batch": len(rows) * args.best_of,
        "retrieval_bank": len(keys),
        "retrieval_seconds": round(retrieval_seconds, 1),
        "score_seconds": round(score_seconds, 1),
        "train_seconds": None if train_seconds is None else round(train_seconds, 1),
        "train_capped": capped,
        "final_step": None if train_curve is None else int(train_curve[-1, 0]),
        "final_train_loss": None if train_curve is None else round(float(train_curve[-1, 1]), 4),
        "first_heldout_loss": None if eval_curve is None else round(float(eval_curve[0, 1]), 4),
        "final_heldout_loss": None if eval_curve is None else round(float(eval_curve[-1, 1]), 4),
        "min_heldout_loss": None if eval_curve is None else round(float(eval_curve[:, 1].min()), 4),
        "min_heldout_train_param_distance": split_row["min_heldout_train_param_distance"],
        "cpu_count": os.cpu_count(),
        "load_avg_1m": round(os.getloadavg()[0], 2),
    }
    if args.grid:
        picks = []
        for family in families:
            picks += [n for n, h in enumerate(heldout) if h["family"] == family][: args.grid_per_family]
        write_grid(
            args.grid,
            [
                (
                    f"{heldout[n]['stem']}: F1 ours {rows[n]['model_f1']:.2f} / retr. {rows[n]['retrieval_f1']:.2f}",
                    heldout[n]["gt"],
                    ours[n],
                    retrieved[n],
                )
                for n in picks
            ],
        )
    if args.loss_plot:
        from sato_jax.eval import pictures

        pictures.save_png(pictures.loss_curve(args.workdir), args.loss_plot)
    emit(summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
