"""Tokenizer benchmark: encode/decode throughput, compression, strips, peak memory.

    python -m benchmarks.tokenizer [PATH ...] [--repeats N] [--sizes 1000,10000,100000] [--no-uv]

PATHs are mesh files or directories (default: ../shared/meshes). Besides the real meshes it times
synthetic closed quad tori of the given face counts (tri mode splits each quad, so a tri-mode torus
of F faces has F/2 quads) to show linearity, and a 20K-face fan around one non-manifold edge. Prints one JSON object per line: one per (mesh, mode,
uv) and a final summary. Each encode and decode is called once untimed (warm-up), then timed
--repeats (>= 3) times, as wall-clock seconds and as process CPU seconds (the CPU figure is the
one-core throughput even when other processes share the machine); every time and rate is reported
as ``<name>_median``, ``<name>_min`` and ``<name>_max`` over those runs (``benchmarks.timing``).
Peak memory is tracemalloc's peak over one encode + decode (a separate, untimed run).
"""

from __future__ import annotations

import argparse
import pathlib
import tracemalloc

import numpy as np

from benchmarks.jsonl import emit
from benchmarks.timing import require_repeats, stats, time_runs
from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.mesh import MESH_SUFFIXES, MeshLoadError, load_mesh
from sato_jax.tokenizer import decode, encode_with_report, mesh_stats, roundtrip_exact

DEFAULT_MESHES = pathlib.Path(__file__).resolve().parents[1].parent / "shared" / "meshes"


def torus(num_quads: int) -> tuple[np.ndarray, np.ndarray]:
    """Closed quad torus with about `num_quads` faces: (V, 3) float64, (F, 4) int64."""
    nv = max(int(round(np.sqrt(num_quads / 1.25))), 3)
    nu = max(int(round(num_quads / nv)), 3)
    i, j = np.meshgrid(np.arange(nu), np.arange(nv), indexing="ij")
    a, b = 2 * np.pi * i / nu, 2 * np.pi * j / nv
    v = np.stack([(2 + np.cos(b)) * np.cos(a), (2 + np.cos(b)) * np.sin(a), np.sin(b)], -1).reshape(-1, 3)
    f = np.stack(
        [i * nv + j, ((i + 1) % nu) * nv + j, ((i + 1) % nu) * nv + (j + 1) % nv, i * nv + (j + 1) % nv], -1
    ).reshape(-1, 4)
    return v, f.astype(np.int64)


def edge_fan(num_faces: int) -> tuple[np.ndarray, np.ndarray]:
    """`num_faces` triangles sharing one edge, apexes below it: the worst non-manifold case (every
    strip starts across that edge). (V, 3) float64, (F, 3) int64."""
    apex = np.random.default_rng(0).normal(size=(num_faces, 3)) * [1, 1, 0.1] - [0, 0, 1]
    v = np.concatenate([[[0, 0, 0], [0, 0, 1]], apex])
    zeros = np.zeros(num_faces, np.int64)
    return v, np.stack([zeros, zeros + 1, np.arange(2, num_faces + 2)], axis=1)


def _timing_fields(name: str, runs, count: int, unit: str) -> dict:
    """``{name}_s`` / ``{name}_cpu_s`` and the ``count``-per-second rates (wall and CPU), each as
    median / min / max over the timed runs."""
    rate = f"{name}_{unit}_per_s"
    wall_rates = stats(count / max(t, 1e-9) for t in runs.wall).fields(rate)
    cpu_rates = stats(count / max(t, 1e-9) for t in runs.cpu).fields(f"{rate}_cpu")
    return {
        **runs.wall_stats.fields(f"{name}_s", 5),
        **runs.cpu_stats.fields(f"{name}_cpu_s", 5),
        **{k: round(v) for k, v in {**wall_rates, **cpu_rates}.items()},
    }


def _peak_mb(fn) -> float:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 2**20
    finally:
        tracemalloc.stop()


def bench_mesh(name: str, vertices, faces, mode: str, face_island, repeats: int) -> dict:
    enc = time_runs(lambda: encode_with_report(vertices, faces, mode=mode, face_island=face_island), repeats)
    tokens, report = enc.result
    dec = time_runs(lambda: decode(tokens, mode=mode), repeats)
    decoded = dec.result
    n_faces = report.cleanup.faces_encoded
    counts = mesh_stats(tokens, n_faces)
    peak = _peak_mb(
        lambda: decode(encode_with_report(vertices, faces, mode=mode, face_island=face_island)[0], mode=mode)
    )
    return {
        "bench": "tokenizer",
        "mesh": name,
        "mode": mode,
        "uv": face_island is not None,
        "faces_in": int(len(faces)),
        "faces": n_faces,
        "tokens": counts["tokens"],
        "comp_rate": round(counts["comp_rate"], 4) if n_faces else None,  # strict JSON: no NaN
        "null_reason": None if n_faces else "comp_rate: no face left after clean-up",
        "strips": counts["strips"],
        "islands": counts["islands"],
        "frac_c1": round(counts["frac_c1"], 4),
        "frac_c2": round(counts["frac_c2"], 4),
        "frac_c3": round(counts["frac_c3"], 4),
        "repeats": repeats,
        **_timing_fields("encode", enc, n_faces, "faces"),
        **_timing_fields("decode", dec, len(tokens), "tokens"),
        "decoded_faces": int(len(decoded.faces)),
        "peak_mem_mb": round(peak, 2),
        "roundtrip": bool(roundtrip_exact(vertices, faces, mode=mode, face_island=face_island)),
    }


def _mesh_files(paths: list[str]) -> list[pathlib.Path]:
    files: list[pathlib.Path] = []
    for p in map(pathlib.Path, paths):
        if p.is_dir():
            files += sorted(f for f in p.rglob("*") if f.suffix.lower() in MESH_SUFFIXES)
        elif p.exists():
            files.append(p)
    return files


def _summary(rows: list[dict]) -> dict:
    real = [r for r in rows if not r["mesh"].startswith(("torus_", "edge_fan_"))]
    tri_real = [r for r in real if r["mode"] == "tri" and not r["uv"]]
    big = [r for r in rows if r["faces"] >= 10_000]
    out = {"bench": "tokenizer", "summary": True, "meshes": len({r["mesh"] for r in real})}
    out["statistic"] = "per-row medians (min / max over rows of each row's median)"
    if tri_real:
        for k in ("comp_rate", "frac_c1", "frac_c2", "frac_c3"):
            values = [r[k] for r in tri_real if r[k] is not None]
            out[f"mean_{k}_tri_real"] = round(float(np.mean(values)), 4) if values else None
    for mode in ("tri", "quad"):
        sel = [r for r in big if r["mode"] == mode]
        if sel:
            cpu = min(r["encode_faces_per_s_cpu_median"] for r in sel)
            out[f"min_encode_faces_per_s_cpu_{mode}_10k+"] = cpu
            out[f"min_encode_faces_per_s_wall_{mode}_10k+"] = min(r["encode_faces_per_s_median"] for r in sel)
        tori = sorted(
            (r for r in rows if r["mesh"].startswith("torus_") and r["mode"] == mode),
            key=lambda r: r["faces"],
        )
        if len(tori) >= 2:  # linearity: CPU µs per face at each size
            out[f"encode_cpu_us_per_face_{mode}"] = {
                str(r["faces"]): round(1e6 * r["encode_cpu_s_median"] / r["faces"], 3) for r in tori
            }
    long = [r["decode_tokens_per_s_cpu_median"] for r in rows if r["tokens"] > 10_000]
    if long:
        out["min_decode_tokens_per_s_cpu"] = min(long)
    if rows:
        out["roundtrip_exact_fraction"] = float(np.mean([r["roundtrip"] for r in rows]))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m benchmarks.tokenizer",
        description=__doc__.split("\n\n")[0],
    )
    p.add_argument("paths", nargs="*", default=[str(DEFAULT_MESHES)], help="mesh files/directories")
    p.add_argument(
        "--repeats",
        type=int,
        default=3,
        help="timed runs per measurement, >= 3, after one untimed run (median, min, max reported)",
    )
    p.add_argument("--sizes", default="1000,10000,100000", help="synthetic torus face counts ('' for none)")
    p.add_argument("--no-uv", action="store_true", help="skip the UV-mode rows of meshes with UV islands")
    args = p.parse_args(argv)
    require_repeats(p, args.repeats)
    try:
        sizes = [int(s) for s in args.sizes.split(",") if s]
    except ValueError:
        p.error(f"--sizes: comma-separated face counts, got {args.sizes!r}")
    missing = [path for path in args.paths if not pathlib.Path(path).exists()]
    if missing:
        p.error(f"no such file or directory: {', '.join(missing)}")
    rows = []
    for size in sizes:
        v, f = torus(size // 2)
        rows.append(bench_mesh(f"torus_{size}", v, f, "tri", None, args.repeats))
        v, f = torus(size)
        rows.append(bench_mesh(f"torus_{size}", v, f, "quad", None, args.repeats))
        for r in rows[-2:]:
            emit(r)
    if args.sizes:
        v, f = edge_fan(20_000)
        for mode in ("tri", "quad"):
            rows.append(bench_mesh("edge_fan_20000", v, f, mode, None, args.repeats))
            emit(rows[-1])
    for path in _mesh_files(args.paths):
        try:
            mesh = load_mesh(path)
        except MeshLoadError as err:
            emit({"bench": "tokenizer", "mesh": path.name, "error": str(err)})
            continue
        variants = [None] if args.no_uv or mesh.face_island is None else [None, mesh.face_island]
        for mode in ("tri", "quad"):
            for islands in variants:
                row = bench_mesh(path.name, mesh.vertices, mesh.faces, mode, islands, args.repeats)
                rows.append(row)
                emit(row)
    emit(_summary(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
