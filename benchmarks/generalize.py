"""Generalisation proof (issues #18, #30): parametric meshes from their point clouds vs retrieval.

    python -m benchmarks.generalize [--config configs/generalize.yaml] [--workdir runs/generalize]
                                    [--train-minutes 60] [--skip-train] [--final-split heldout]

1. Trains ``configs/generalize.yaml`` with ``python -m sato_jax.train`` (parametric families,
   :mod:`sato_jax.data.parametric`; the trainer's eval split is the *validation* split, so
   ``metrics.jsonl`` holds the validation loss curve). ``--train-minutes`` is a hard wall-clock
   cap: past it the trainer gets SIGTERM, saves a checkpoint and stops.
2. Checks the three splits in code: every training, held-out and validation parameter vector obeys
   its strata rule; reports the nearest training vector of each held-out and validation one.
3. Chooses on the validation split, never on held-out (``select_*`` rows): the retrieval shortlist
   (the smallest whose widening no longer moves the median F1 by more than
   ``--shortlist-tolerance``), the sampling temperature and top-p, the checkpoint, and K of
   best-of-K. A value given on the command line is used as is and not chosen.
4. Scores the held-out split once with those choices: for each held-out mesh (a seeded quarter
   turn, normalized, written as OBJ) samples its condition cloud from the file the way
   ``python -m sato_jax.generate --input`` does, draws K sequences per cloud in one batch, keeps the
   draw whose surface is nearest to the input cloud (Chamfer; the input only, as ``generate
   --best-of`` does) and scores it, and draw 0 alone (the single-draw score), against the ground
   truth (CD, NC, HD from ``--eval-points`` samples per side; F1 at 0.003 from its own
   ``--f1-points`` samples, enough that the ground truth against itself scores ``self_f1`` >= 0.97).
5. Retrieval baseline, same clouds: the training mesh (any of its 4 quarter turns, the
   augmentations the model trained on) nearest to the cloud by Chamfer distance — a 128-point
   Chamfer over the whole bank, then exact Chamfer with the full cloud on the shortlist.
6. Paired bootstrap 90 % intervals of median(model F1) − median(retrieval F1) over the scored
   meshes, for the single draw and for best-of-K.

stdout: JSON lines — ``split_check``, ``select_shortlist`` / ``select_sampling`` /
``select_checkpoint`` / ``select_best_of`` rows (validation), one ``heldout`` row per scored mesh,
``family`` rows, last ``generalize_summary``. A held-out row's ``*_vertex_error_cells`` is the
median distance from each output vertex to the nearest ground-truth vertex in grid cells (F1's τ is
1.5). The ``select_sampling`` / ``select_checkpoint`` rows carry per-family validation figures
(F1, vertex error, triangle-count match) and the ``select_shortlist`` rows retrieval's, so
``--checkpoint-plot`` draws each family's validation curve over the checkpoints against its
retrieval level — where a family stands and whether it is still rising. ``--grid`` /
``--loss-plot`` / ``--faces-plot`` / ``--checkpoint-plot`` write the pictures. ``--final-split
validation`` scores the validation split in step 4 instead (explore without touching held-out).
"""

from __future__ import annotations

import argparse
import contextlib
import multiprocessing
import os
import pathlib
import sys
import time

import numpy as np

from benchmarks.jsonl import emit
from benchmarks.trainer_run import add_hugepage_flag, run_trainer

COARSE_POINTS = 128
RETRIEVAL_SAMPLES = 8192  # surface samples of a shortlisted candidate for its exact Chamfer
EMPTY_SCORE = {"f1": 0.0, "cd": None, "nc": None, "hd": None, "error": "no face decoded"}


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


# ----------------------------------------------------------------------------- training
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


# ----------------------------------------------------------------------------- split check
def check_split(source) -> dict:
    """Verify the strata rule on every item; the smallest held-out / validation ↔ train distances."""
    from sato_jax.data import parametric

    cfg = source.cfg
    splits = source.splits()
    by_family: dict[str, list[dict]] = {}
    for i in splits["train"]:
        family, params = source.params(int(i))
        parametric.check_split(family, params, "train", cfg.strata)
        by_family.setdefault(family, []).append(params)
    row = {
        "name": "split_check",
        "train_meshes": len(splits["train"]),
        "heldout_meshes": len(splits["heldout"]),
        "validation_meshes": len(splits["validation"]),
        "strata": 2 * cfg.strata,
        "all_train_in_train_strata": True,
    }
    for split in ("heldout", "validation"):
        nearest = []
        for i in splits[split]:
            family, params = source.params(int(i))
            parametric.check_split(family, params, split, cfg.strata)
            nearest.append(
                min(parametric.normalized_param_distance(family, params, t) for t in by_family[family])
            )
        row[f"all_{split}_in_{split}_strata"] = True
        row[f"min_{split}_train_param_distance"] = round(float(min(nearest)), 5) if nearest else None
        row[f"median_{split}_train_param_distance"] = round(float(np.median(nearest)), 5) if nearest else None
    row["bound"] = round(1 / (8 * cfg.strata), 5)  # held-out ↔ train; validation has none
    return row


# ----------------------------------------------------------------------------- workers
@contextlib.contextmanager
def worker_pool(workers: int):
    """A ``run(fn, jobs) -> list`` over ``workers`` spawned processes (in this process for 1), opened
    once for every stage (a spawned process takes seconds to import the package)."""
    if workers <= 1:
        yield lambda fn, jobs: list(map(fn, jobs))
        return
    with multiprocessing.get_context("spawn").Pool(workers) as pool:
        yield lambda fn, jobs: pool.map(fn, jobs, chunksize=1)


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


def candidate_chamfers(job) -> np.ndarray:
    """Exact Chamfer of one cloud to each of its shortlisted bank entries, (S,) float64; runs in a
    worker. Candidate (i, k)'s surface samples come from ``default_rng([seed, 11, i, k])``, so its
    distance does not depend on the shortlist it is in (a wider shortlist only adds candidates)."""
    from sato_jax.data.sources import ParametricSource
    from sato_jax.sampling.rerank import cloud_chamfer

    cloud_xyz, candidates, parametric_cfg, seed = job
    source = ParametricSource(parametric_cfg)
    out = np.zeros(len(candidates))
    for j, (i, k) in enumerate(candidates):
        out[j] = cloud_chamfer(
            cloud_xyz, turned_mesh(source, i, k), RETRIEVAL_SAMPLES, np.random.default_rng([seed, 11, i, k])
        )
    return out


def shortlists(points: np.ndarray, keys, bank, depth: int, source, seed: int, run, coarse_run):
    """Per cloud of ``points`` (N, P, C): its ``depth`` nearest bank entries by the coarse pass, in
    coarse order, and their exact Chamfer distances: [([(i, k)], (depth,) float64)]."""
    listed = []
    for cloud in points:
        coarse = coarse_chamfer(cloud[:COARSE_POINTS, :3], bank, coarse_run)
        listed.append([keys[j] for j in np.argsort(coarse, kind="stable")[:depth]])
    jobs = [
        (cloud[:, :3].astype(np.float64), cands, source.cfg, seed) for cloud, cands in zip(points, listed)
    ]
    return list(zip(listed, run(candidate_chamfers, jobs)))


def retrieved_within(listed, size: int) -> list[tuple[int, int, float]]:
    """(source id, quarter turns, exact Chamfer) of the nearest among each cloud's first ``size``."""
    out = []
    for cands, dists in listed:
        j = int(np.argmin(dists[:size]))
        out.append((*cands[j], float(dists[j])))
    return out


def turned_mesh(source, i: int, k: int):
    """Training/held-out/validation mesh ``i`` turned by ``k`` quarter turns and normalized, as the
    pipeline augments it (normalizing after the turn equals turning after it for quarter turns)."""
    from sato_jax.data.pipeline import rotate_z
    from sato_jax.mesh import Mesh, normalize_vertices

    mesh = source.load(i)
    return Mesh(normalize_vertices(rotate_z(mesh.vertices, k)), mesh.faces, mesh.face_island)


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


def vertex_error_cells(pred, gt) -> float | None:
    """Median distance from each vertex of ``pred`` to the nearest vertex of ``gt``, in grid cells
    (1 / 512 of the normalized extent): how precisely the model places vertices. F1's τ = 0.003 is
    1.5 cells, so a median well above that is what F1 cannot forgive. None: no prediction."""
    from scipy.spatial import cKDTree

    from sato_jax.tokenizer.vocab import GRID

    if pred is None:
        return None
    distances = cKDTree(np.asarray(gt.vertices, np.float64)).query(np.asarray(pred.vertices, np.float64))[0]
    return round(float(np.median(distances) * GRID), 3)


def score_pairs(pairs: dict, sample_counts: tuple[int, int], seed: int, run) -> dict:
    """{key: (pred Mesh | None, gt Mesh)} → {key: metrics}; a missing prediction scores F1 0."""
    jobs = [(key, pred, gt, sample_counts, seed) for key, (pred, gt) in pairs.items() if pred is not None]
    scores = dict(run(_score, jobs))
    return {key: scores.get(key, EMPTY_SCORE) for key in pairs}


def _median(values) -> float | None:
    finite = [v for v in values if v is not None and np.isfinite(v)]
    return round(float(np.median(finite)), 6) if finite else None


def _by_family(items, values, reduce=None) -> dict:
    """{family: ``reduce`` (default: the median) of ``values``} over ``items`` (dicts with a
    ``family``), families in order of first appearance."""
    reduce = reduce or _median
    families = dict.fromkeys(item["family"] for item in items)
    return {
        family: reduce([v for item, v in zip(items, values) if item["family"] == family])
        for family in families
    }


def _fraction(flags) -> float:
    return round(float(np.mean(flags)), 4)


def _same_triangle_count(pred, gt) -> bool:
    """Whether ``pred`` has as many triangles as the ground truth, a quad counting two (a quad
    mesh's faces can pair its triangles differently and still be the same surface). False: nothing
    decoded."""
    return pred is not None and len(pred.triangles()) == len(gt.triangles())


def _decoded(meshes) -> float:
    return round(float(np.mean([m is not None for m in meshes])), 4)


# ----------------------------------------------------------------------------- sampling
def sample_draws(cfg, params, points, draws: int, temperature: float, top_p: float, args):
    """``draws`` sequences per cloud in one batch, decoded: ([Mesh | None] with row c * N + n the
    draw c of cloud n — so rows :N are what a single-draw run samples — and the sampler result)."""
    from sato_jax.sampling.sampler import Sampler

    result = Sampler(cfg.model).generate(
        params,
        np.tile(points, (draws, 1, 1)),
        temperature=temperature,
        top_p=top_p,
        max_tokens=cfg.model.window,
        seed=args.seed,
        uv=cfg.data.uv,
        chunk_tokens=args.chunk_tokens,
        progress=not args.no_progress,
    )
    return decode_rows(result, cfg.data.mode), result


def draw_distances(meshes, points, draws: int, seed: int) -> np.ndarray:
    """[N, draws] Chamfer distances of each cloud's draws to the cloud (inf: nothing decoded)."""
    from sato_jax.sampling.rerank import pick_nearest

    count = len(points)
    return np.stack(
        [pick_nearest(points[n, :, :3], meshes[n::count][:draws], seed=seed)[1] for n in range(count)]
    )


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


# ----------------------------------------------------------------------------- splits
def prepare_split(source, split: str, out_dir: pathlib.Path, num_points: int, seed: int):
    """The meshes of ``split`` as the benchmark scores them: each turned by a seeded quarter turn,
    normalized, written as OBJ, its condition cloud sampled from that file as ``generate --input``
    does. ([dict(id, family, stem, gt, rotation)], (N, P, C) float32 clouds)."""
    from sato_jax.mesh import write_mesh
    from sato_jax.sampling.condition import load_condition_points

    out_dir.mkdir(parents=True, exist_ok=True)
    # held-out keeps the stream of the earlier runs (same quarter turns); validation has its own
    rng = np.random.default_rng([seed, 3] if split == "heldout" else [seed, 3, 1])
    items, clouds = [], []
    for i in source.splits()[split]:
        family, _ = source.params(int(i))
        k = int(rng.integers(0, 4))
        gt = turned_mesh(source, int(i), k)
        stem = f"{source.locate(int(i))[1]:02d}_{family}"
        gt_path = write_mesh(
            out_dir / f"{stem}_gt.obj", gt, f"{split} {source.name(int(i))} rotated {k * 90} deg"
        )
        items.append(dict(id=int(i), family=family, stem=stem, gt=gt, rotation=90 * k))
        clouds.append(load_condition_points(gt_path, num_points, seed=seed))
    return items, np.stack(clouds).astype(np.float32)


# ----------------------------------------------------------------------------- selection (validation)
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
    medians = {size: _median(values) for size, values in f1.items()}
    family_medians = {size: _by_family(val, values) for size, values in f1.items()}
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
        validation_single_draw_median_f1=_median(f1),
        decoded_fraction=_decoded(meshes),
        validation_family_single_draw_median_f1=_by_family(val, f1),
        validation_family_vertex_error_cells=_by_family(
            val, [vertex_error_cells(meshes[n], v["gt"]) for n, v in enumerate(val)]
        ),
        validation_family_same_triangle_count=_by_family(
            val, [_same_triangle_count(meshes[n], v["gt"]) for n, v in enumerate(val)], _fraction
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


def best_of_picks(distances: np.ndarray, k: int) -> np.ndarray:
    """(N,) int: per cloud the draw among its first ``k`` nearest to the cloud (ties: the first)."""
    return np.argmin(distances[:, :k], axis=1)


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
        median = _median([scores[(n, int(c))]["f1"] for n, c in enumerate(picks[k])])
        emit(
            name="select_best_of",
            best_of=k,
            temperature=temperature,
            top_p=top_p,
            validation_median_f1=median,
            decoded_fraction=_decoded([meshes[n + int(c) * count] for n, c in enumerate(picks[k])]),
        )
        if best is None or median > best[0]:
            best = (median, k)
    return best[1]


# ----------------------------------------------------------------------------- pictures
def write_grid(path, rows) -> None:
    """rows: [(title, gt Mesh, ours Mesh | None, retrieved Mesh)] → PNG, one row per scored mesh."""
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
        for c, (mesh, label) in enumerate(((gt, f"GT {title}"), (ours, "ours"), (retrieved, "retrieval"))):
            ax = fig.add_subplot(len(rows), 3, 3 * r + c + 1, projection="3d")
            pictures.draw_mesh(ax, mesh if mesh is not None else empty, "iso", title=label if c else title)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.98, wspace=0, hspace=0.12)
    pictures.save_png(fig, path)


def write_faces_plot(path, rows, families, split: str) -> None:
    """Median F1 against the ground truth's face count, one panel per family and one for all:
    single draw, best-of-K and retrieval (the held-out rows' ``gt_faces`` / ``*_f1``)."""
    from sato_jax.eval import pictures

    series = (("single_f1", "single draw", "#d62728"), ("model_f1", "best of K", "#1f77b4"))
    series += (("retrieval_f1", "retrieval", "#7f7f7f"),)
    panels = [*families, "all"]
    cols = 4
    fig, axes = pictures.plt.subplots(
        (len(panels) + cols - 1) // cols,
        cols,
        figsize=(12, 3 * ((len(panels) + cols - 1) // cols)),
        squeeze=False,
    )
    for ax, family in zip(axes.flat, panels):
        sub = [r for r in rows if family in ("all", r["family"])]
        counts = sorted({r["gt_faces"] for r in sub})
        for key, label, color in series:
            medians = [np.median([r[key] for r in sub if r["gt_faces"] == c]) for c in counts]
            ax.plot(counts, medians, "o-", color=color, label=label, markersize=4)
        ax.set_title(f"{family} ({len(sub)} {split})", fontsize=9)
        ax.set_ylim(0, 1)
        ax.set_xlabel("faces (ground truth)", fontsize=8)
        ax.set_ylabel("median F1", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    pictures.save_png(fig, path)


def write_checkpoint_plot(
    path, curve: dict, retrieval: dict | None, temperature: float, top_p: float
) -> None:
    """Per family against the checkpoint step (``curve``: {step: ``_score_single_draws`` dict}), the
    validation single draw's median F1 (each family's retrieval median on validation dashed where
    measured: ``retrieval`` {family: F1}, the chosen shortlist's), its median vertex error in grid
    cells (F1's tolerance, 1.5 cells, dotted) and the fraction of draws with the right triangle
    count — each panel whose field the curve holds."""
    from sato_jax.eval import pictures

    steps = sorted(curve)
    families = list(curve[steps[-1]]["validation_family_single_draw_median_f1"])
    panels = (
        ("validation_family_single_draw_median_f1", "median F1", "dashed: retrieval"),
        ("validation_family_vertex_error_cells", "median vertex error, grid cells", "dotted: F1's tolerance"),
        ("validation_family_same_triangle_count", "draws with the right triangle count", ""),
    )
    panels = tuple(panel for panel in panels if panel[0] in curve[steps[-1]])
    colors = pictures.plt.get_cmap("tab10")
    fig, axes = pictures.plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.8), squeeze=False)
    axes = axes[0]
    for ax, (key, label, note) in zip(axes, panels):
        for c, family in enumerate(families):
            values = [curve[s][key].get(family) for s in steps]
            ax.plot(steps, [np.nan if v is None else v for v in values], "o-", color=colors(c), label=family)
            if key.endswith("median_f1") and retrieval and retrieval.get(family) is not None:
                ax.axhline(retrieval[family], color=colors(c), linestyle="--", linewidth=1)
        ax.set_title(f"{label}{'; ' + note if note else ''}", fontsize=9)
        ax.set_xlabel("checkpoint step", fontsize=8)
        ax.set_xticks(steps)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if key.endswith("_cells"):
            ax.set_yscale("log")
            ax.axhline(1.5, color="black", linestyle=":", linewidth=1)
        else:
            ax.set_ylim(0, 1.02)
    axes[0].legend(fontsize=7, ncol=2)
    fig.suptitle(f"validation single draw per family (T {temperature}, top-p {top_p})", fontsize=10)
    fig.tight_layout()
    pictures.save_png(fig, path)


# ----------------------------------------------------------------------------- main
def _error(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    check_args(parser, args)
    started = time.perf_counter()
    train_seconds, capped = (None, False) if args.skip_train else train(args)

    import jax
    import orbax.checkpoint as ocp

    from sato_jax.data.sources import ParametricSource, make_source
    from sato_jax.eval.bootstrap import paired_median_difference_ci
    from sato_jax.eval.pictures import read_metrics_jsonl
    from sato_jax.generate import quiet_checkpoint_io
    from sato_jax.mesh import write_mesh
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
    split_row = check_split(source)
    emit(split_row)
    workdir = pathlib.Path(args.workdir)

    with worker_pool(args.workers) as run:
        t0 = time.perf_counter()
        keys, bank = retrieval_bank(source, args.seed)
        coarse_run = jax.jit(_coarse_chamfer_chunks)  # compiled once for all queries
        val, val_points = (None, None)
        if source.cfg.num_validation:
            val, val_points = prepare_split(
                source, "validation", workdir / "validation_eval", cfg.data.num_points, args.seed
            )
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
            temperature, top_p, measured = select_sampling(
                cfg, params, sampling_step, val, val_points, args, run
            )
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
        selection_seconds = time.perf_counter() - t0
        emit(
            name="selection",
            split="validation",
            retrieval_shortlist=shortlist,
            shortlist_converged=converged,
            temperature=temperature,
            top_p=top_p,
            checkpoint_step=int(step),
            best_of=best_of,
            seconds=round(selection_seconds, 1),
        )

        # ------------------------------------------------ the one scoring of the final split
        split = args.final_split
        out_dir = pathlib.Path(args.out or workdir / f"{split}_eval")
        if split == "validation":
            final, points = val, val_points
        else:
            final, points = prepare_split(source, split, out_dir, cfg.data.num_points, args.seed)
        t0 = time.perf_counter()
        retrieved_keys = retrieved_within(
            shortlists(points, keys, bank, shortlist, source, args.seed, run, coarse_run), shortlist
        )
        retrieved = [turned_mesh(source, i, k) for i, k, _ in retrieved_keys]
        for h, mesh, (i, k, d) in zip(final, retrieved, retrieved_keys):
            h.update(retrieved_id=i, retrieved_rotation=90 * k, retrieval_chamfer=round(d, 6))
            write_mesh(out_dir / f"{h['stem']}_retrieved.obj", mesh, f"retrieved {source.name(i)}")
        retrieval_seconds = time.perf_counter() - t0

        count = len(final)
        draws, result = sample_draws(cfg, params, points, best_of, temperature, top_p, args)
        distances = draw_distances(draws, points, best_of, args.seed)
        picks = best_of_picks(distances, best_of)
        ours = [draws[n + int(c) * count] for n, c in enumerate(picks)]
        single = draws[:count]
        for h, mesh in zip(final, ours):
            if mesh is not None:
                write_mesh(
                    out_dir / f"{h['stem']}_ours.obj", mesh, f"generated from the cloud of {h['stem']}"
                )

        pairs = {}
        for n, h in enumerate(final):
            pairs[("self", n)] = (h["gt"], h["gt"])
            pairs[("retrieval", n)] = (retrieved[n], h["gt"])
            pairs[("ours", n)] = (ours[n], h["gt"])
            if picks[n] != 0:  # draw 0 is the kept one otherwise: scored once
                pairs[("single", n)] = (single[n], h["gt"])
        t0 = time.perf_counter()
        scores = score_pairs(pairs, (args.eval_points, args.f1_points), args.seed, run)
        score_seconds = time.perf_counter() - t0

    rows = []
    for n, h in enumerate(final):
        row_of = n + int(picks[n]) * count
        single_m = scores[("single", n)] if picks[n] != 0 else scores[("ours", n)]
        row = {
            "name": split,
            "index": n,
            "family": h["family"],
            "rotation": h["rotation"],
            "gt_faces": int(len(h["gt"].faces)),
            "decoded": ours[n] is not None,
            "pred_faces": 0 if ours[n] is None else int(ours[n].num_faces),
            "pred_tokens": int(result.lengths[row_of]),
            "ended": bool(result.ended[row_of]),
            "picked_draw": int(picks[n]),
            "draw_chamfers": [round(float(d), 6) if np.isfinite(d) else None for d in distances[n]],
            **{f"model_{k}": v for k, v in scores[("ours", n)].items()},
            "model_vertex_error_cells": vertex_error_cells(ours[n], h["gt"]),
            "single_f1": single_m["f1"],
            "single_decoded": single[n] is not None,
            "single_vertex_error_cells": vertex_error_cells(single[n], h["gt"]),
            "single_same_triangle_count": _same_triangle_count(single[n], h["gt"]),
            **{f"retrieval_{k}": v for k, v in scores[("retrieval", n)].items()},
            "self_f1": scores[("self", n)]["f1"],
            "retrieval_chamfer": h["retrieval_chamfer"],
        }
        rows.append(row)
        emit(row)

    families = sorted({r["family"] for r in rows}, key=[r["family"] for r in rows].index)
    family_rows = {}
    for family in families:
        sub = [r for r in rows if r["family"] == family]
        family_rows[family] = dict(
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
            single_draw_median_vertex_error_cells=_median([r["single_vertex_error_cells"] for r in sub]),
            single_draw_same_triangle_count=_fraction([r["single_same_triangle_count"] for r in sub]),
            decoded_fraction=_decoded([ours[n] for n, r in enumerate(rows) if r["family"] == family]),
        )
        emit(family_rows[family])

    series = read_metrics_jsonl(os.path.join(args.workdir, "metrics.jsonl"))[0]
    eval_curve = series.get("eval_loss")
    train_curve = series.get("loss")
    eval_name = "validation" if source.cfg.num_validation else "heldout"  # what the trainer evaluated
    model_f1 = [r["model_f1"] for r in rows]
    single_f1 = [r["single_f1"] for r in rows]
    retrieval_f1 = [r["retrieval_f1"] for r in rows]
    model_median, single_median, retrieval_median = map(_median, (model_f1, single_f1, retrieval_f1))
    decoded_fraction = float(np.mean([r["decoded"] for r in rows]))
    single_decoded = float(np.mean([r["single_decoded"] for r in rows]))

    def ci(values):
        low, high = paired_median_difference_ci(
            values, retrieval_f1, resamples=args.bootstrap_resamples, seed=args.seed
        )
        return [round(low, 4), round(high, 4)]

    single_ci, best_ci = ci(single_f1), ci(model_f1)
    hard = [f for f in ("tube", "stairs", "torus") if f in family_rows]
    single_target = bool(
        single_median >= retrieval_median + 0.05 and single_ci[0] > 0 and single_decoded >= 0.95
    )
    best_target = bool(model_median >= retrieval_median + 0.15 and decoded_fraction >= 0.95)
    family_target = all(
        family_rows[f]["single_draw_median_f1"] >= family_rows[f]["retrieval_median_f1"] for f in hard
    )
    summary = {
        "name": "generalize_summary",
        "scored_split": split,
        "model_median_f1": model_median,
        "retrieval_median_f1": retrieval_median,
        "decoded_fraction": round(decoded_fraction, 4),
        "target_met": bool(single_target and best_target and family_target),
        "single_draw_target_met": single_target,
        "best_of_target_met": best_target,
        "family_target_met": family_target,
        "best_of": best_of,
        "single_draw_median_f1": single_median,
        "single_draw_diff_ci": single_ci,
        "best_of_diff_ci": best_ci,
        "bootstrap_resamples": args.bootstrap_resamples,
        "single_draw_mean_f1": round(float(np.mean(single_f1)), 4),
        "single_draw_decoded_fraction": round(single_decoded, 4),
        "family_single_vs_retrieval": {
            f: [family_rows[f]["single_draw_median_f1"], family_rows[f]["retrieval_median_f1"]] for f in hard
        },
        "model_median_cd": _median([r["model_cd"] for r in rows]),
        "retrieval_median_cd": _median([r["retrieval_cd"] for r in rows]),
        "model_median_nc": _median([r["model_nc"] for r in rows]),
        "retrieval_median_nc": _median([r["retrieval_nc"] for r in rows]),
        "model_mean_f1": round(float(np.mean(model_f1)), 4),
        "retrieval_mean_f1": round(float(np.mean(retrieval_f1)), 4),
        "self_f1_min": min(r["self_f1"] for r in rows),
        "heldout_meshes": len(rows),
        "families": len(families),
        "eval_points": args.eval_points,
        "f1_points": args.f1_points,
        "temperature": temperature,
        "top_p": top_p,
        "checkpoint_step": int(step),
        "retrieval_shortlist": shortlist,
        "shortlist_converged": converged,
        "generated_tokens": result.generated_tokens,
        "generation_seconds": round(result.seconds, 2),
        "tokens_per_s_batch": round(result.generated_tokens / max(result.seconds, 1e-9), 1),
        "batch": count * best_of,
        "retrieval_bank": len(keys),
        "selection_seconds": round(selection_seconds, 1),
        "retrieval_seconds": round(retrieval_seconds, 1),
        "score_seconds": round(score_seconds, 1),
        "train_seconds": None if train_seconds is None else round(train_seconds, 1),
        "train_capped": capped,
        "train_malloc_hugepages": None if args.skip_train else args.malloc_hugepages == "on",
        "total_seconds": round(time.perf_counter() - started, 1),
        "final_step": None if train_curve is None else int(train_curve[-1, 0]),
        "final_train_loss": None if train_curve is None else round(float(train_curve[-1, 1]), 4),
        "eval_loss_split": eval_name,
        f"first_{eval_name}_loss": None if eval_curve is None else round(float(eval_curve[0, 1]), 4),
        f"final_{eval_name}_loss": None if eval_curve is None else round(float(eval_curve[-1, 1]), 4),
        f"min_{eval_name}_loss": None if eval_curve is None else round(float(eval_curve[:, 1].min()), 4),
        "min_heldout_train_param_distance": split_row["min_heldout_train_param_distance"],
        "cpu_count": os.cpu_count(),
        "load_avg_1m": round(os.getloadavg()[0], 2),
    }
    if args.grid:
        shown = []
        for family in families:
            shown += [n for n, h in enumerate(final) if h["family"] == family][: args.grid_per_family]
        write_grid(
            args.grid,
            [
                (
                    f"{final[n]['stem']}: F1 ours {rows[n]['model_f1']:.2f} / retr. {rows[n]['retrieval_f1']:.2f}",
                    final[n]["gt"],
                    ours[n],
                    retrieved[n],
                )
                for n in shown
            ],
        )
    if args.faces_plot:
        write_faces_plot(args.faces_plot, rows, families, split)
    if args.checkpoint_plot:  # check_args refused it with --checkpoint-step: the curve was measured
        write_checkpoint_plot(args.checkpoint_plot, checkpoint_curve, val_retrieval, temperature, top_p)
    if args.loss_plot:
        from sato_jax.eval import pictures

        pictures.save_png(pictures.loss_curve(args.workdir), args.loss_plot)
    emit(summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
