"""Data-pipeline benchmark: examples/s per worker core on 5K-face meshes with 81,920 points.

    python -m benchmarks.data [--faces 5000] [--num-points 81920] [--window 9216] [--examples 48]
                              [--batch-size 4] [--mode tri|quad] [--workers 0] [--repeats 3]

Builds 16 distinct bumpy quad tori of ``--faces`` triangles (``--faces / 2`` quads; tri mode
encodes the fan split, so the tokenizer sees exactly ``--faces`` faces), writes them to a temporary
ArrayRecord shard (as the preprocessing CLI would) and measures:

- ``stages``: the per-example time split (record decode, filters, rotate + normalize, tokenize,
  point sampling, crop), milliseconds of process CPU time: one untimed pass over the 16 records,
  then ``--repeats`` (>= 3) timed passes; each pass gives the mean per example, reported as
  ``<stage>_ms_median`` / ``_min`` / ``_max`` over the passes;
- ``pipeline``: the real ``make_dataset`` iterator (Grain, shuffle, prefetch thread, batching):
  one untimed batch (worker start, first reads), then ``--repeats`` timed runs of ``--examples``
  examples each from the same iterator. ``examples_per_s_per_core`` = examples / process CPU
  seconds (all threads of this process), the figure that does not depend on what else runs on the
  machine; ``examples_per_s_wall`` is plain wall-clock; both, and ``cpu_s`` / ``wall_s``, as
  ``_median`` / ``_min`` / ``_max`` over the runs. With ``--workers W`` the CPU time of worker
  processes is not visible here, so the per-core figure is wall throughput / W instead.

One JSON object per line on stdout.
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time

import numpy as np

from benchmarks.jsonl import emit
from benchmarks.timing import require_repeats, stats
from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.config import load_config
from sato_jax.data.config import FilterConfig
from sato_jax.data.filters import filter_mesh
from sato_jax.data.pipeline import crop_start, crop_window, make_dataset, rotate_z
from sato_jax.data.records import mesh_to_record, record_to_mesh, shard_name, write_shard
from sato_jax.mesh import Mesh, normalize_vertices, sample_surface


def bumpy_torus(num_tris: int, seed: int) -> Mesh:
    """A closed quad torus of num_tris / 2 quads with random radii and smooth radial bumps."""
    rng = np.random.default_rng(seed)
    quads = num_tris // 2
    n_minor = int(round(np.sqrt(quads / 4)))
    n_major = quads // n_minor
    i, j = np.meshgrid(np.arange(n_major), np.arange(n_minor), indexing="ij")
    a, b = 2 * np.pi * i / n_major, 2 * np.pi * j / n_minor
    major, minor = rng.uniform(1.5, 3.0), 1.0
    bump = 1 + 0.15 * np.sin(rng.integers(2, 7) * a + rng.uniform(0, 6)) * np.cos(rng.integers(1, 4) * b)
    r = minor * bump
    v = np.stack(
        [(major + r * np.cos(b)) * np.cos(a), (major + r * np.cos(b)) * np.sin(a), r * np.sin(b)], -1
    )
    nxt_i, nxt_j = (i + 1) % n_major, (j + 1) % n_minor
    f = np.stack([i * n_minor + j, nxt_i * n_minor + j, nxt_i * n_minor + nxt_j, i * n_minor + nxt_j], -1)
    return Mesh(v.reshape(-1, 3), f.reshape(-1, 4).astype(np.int64), None)


STAGES = ("decode", "filter", "rotate_normalize", "tokenize", "sample", "crop")


def _stage_pass(records: list[bytes], args, filters: FilterConfig, rep: int) -> tuple[dict, int]:
    """One pass over every record: (mean CPU seconds per example of each stage, tokens per mesh)."""
    from sato_jax.tokenizer import encode

    totals = dict.fromkeys(STAGES, 0.0)
    tokens_seen = 0
    clock = time.process_time
    for k, rec in enumerate(records):
        rng = np.random.default_rng([rep, k])
        t0 = clock()
        mesh, _ = record_to_mesh(rec)
        t1 = clock()
        mesh = filter_mesh(mesh, filters).mesh
        t2 = clock()
        verts = normalize_vertices(rotate_z(mesh.vertices, int(rng.integers(4))))
        t3 = clock()
        tokens = encode(verts, mesh.faces, mode=args.mode)
        t4 = clock()
        xyz, normals = sample_surface(verts, mesh.faces, args.num_points, rng)
        points = np.concatenate([xyz, normals], 1).astype(np.float32)
        t5 = clock()
        crop_window(tokens, crop_start(len(tokens), args.window, rng), args.window)
        t6 = clock()
        del points
        for key, dt in zip(totals, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4, t6 - t5)):
            totals[key] += dt
        tokens_seen += len(tokens)
    return {k: v / len(records) for k, v in totals.items()}, tokens_seen // len(records)


def stage_split(records: list[bytes], args, filters: FilterConfig) -> dict:
    """CPU ms per example of each stage: one untimed pass over the records, then ``args.repeats``
    timed passes; ``<stage>_ms_median`` / ``_min`` / ``_max`` over the passes' means."""
    _stage_pass(records, args, filters, rep=0)  # warm-up
    passes = [_stage_pass(records, args, filters, rep) for rep in range(1, args.repeats + 1)]
    out = {}
    for key in STAGES:
        out.update(stats(1e3 * means[key] for means, _ in passes).fields(f"{key}_ms", 3))
    out.update(stats(1e3 * sum(means.values()) for means, _ in passes).fields("total_ms", 3))
    out["tokens_per_mesh"] = passes[0][1]
    return out


def main(argv=None) -> None:
    p = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m benchmarks.data",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("--faces", type=int, default=5000, help="triangles per benchmark mesh")
    p.add_argument("--num-points", type=int, default=81920, help="surface points per example")
    p.add_argument("--window", type=int, default=9216, help="training window (tokens)")
    p.add_argument("--examples", type=int, default=48, help="examples pulled through the pipeline")
    p.add_argument("--batch-size", type=int, default=4, help="examples per batch")
    p.add_argument("--mode", choices=("tri", "quad"), default="tri", help="tokenizer mode")
    p.add_argument("--workers", type=int, default=0, help="data.worker_count (Grain worker processes)")
    p.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="timed passes / pipeline runs, >= 3, after one untimed one (median, min, max reported)",
    )
    args = p.parse_args(argv)
    require_repeats(p, args.repeats)

    meshes = [bumpy_torus(args.faces, s) for s in range(16)]
    records = [mesh_to_record(m, f"torus{s}") for s, m in enumerate(meshes)]
    filters = FilterConfig(min_faces=100, max_faces=10**6)
    faces = int(meshes[0].faces.shape[0] * 2)
    common = {"faces": faces, "num_points": args.num_points, "window": args.window, "mode": args.mode}
    common["repeats"] = args.repeats
    emit({"name": "stages", **common, **stage_split(records, args, filters)})

    with tempfile.TemporaryDirectory() as tmp:
        write_shard(os.path.join(tmp, shard_name(0, 1)), records)
        cfg = load_config(
            None,
            overrides=[
                "data.source=arrayrecord",
                f"data.path={tmp}",
                f"data.mode={args.mode}",
                f"data.window={args.window}",
                f"data.num_points={args.num_points}",
                f"data.batch_size={args.batch_size}",
                f"data.worker_count={args.workers}",
                "data.eval_fraction=0",
                "data.filters.min_faces=100",
                "data.filters.max_faces=1000000",
            ],
        )
        n_batches = max(1, args.examples // args.batch_size)
        walls, cpus = [], []
        with make_dataset(cfg.data, process_index=0, process_count=1) as it:
            next(it)  # warm-up: worker start, first reads
            for _ in range(args.repeats):
                w0, c0 = time.perf_counter(), time.process_time()
                for _ in range(n_batches):
                    next(it)
                walls.append(time.perf_counter() - w0)
                cpus.append(time.process_time() - c0)
        examples = n_batches * args.batch_size
        if args.workers == 0:
            per_core = [examples / cpu for cpu in cpus]
        else:
            per_core = [examples / wall / args.workers for wall in walls]
        split = stage_split(records[:4], args, filters)
        emit(
            {
                "name": "pipeline",
                **common,
                "workers": args.workers,
                "examples": examples,
                **stats(per_core).fields("examples_per_s_per_core", 2),
                **stats(examples / wall for wall in walls).fields("examples_per_s_wall", 2),
                **stats(cpus).fields("cpu_s", 3),
                **stats(walls).fields("wall_s", 3),
                "target_examples_per_s_per_core": 20,
                "time_split_ms": {k: v for k, v in split.items() if "_ms_" in k},
                "cpu_count": os.cpu_count(),
                "load_avg_1m": round(os.getloadavg()[0], 2),
            }
        )


if __name__ == "__main__":
    main()
