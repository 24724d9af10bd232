"""Evaluation benchmarks: metric speed on one core, the sampling floor, unwrap and render cost.

    python -m benchmarks.eval [--repeats 5] [--quick]

One JSON object per line on stdout. Uses ../shared/meshes (SATO_SHARED_MESHES) when present,
procedural spheres otherwise. Threads are pinned to one (the issue's target is one core). Every
timed figure (metrics pair, unwrap, render) is one untimed call, then ``--repeats`` (>= 3) timed
calls, reported as ``seconds_median``, ``seconds_min`` and ``seconds_max`` (``benchmarks.timing``).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")  # before NumPy/SciPy load their BLAS

import argparse  # noqa: E402
import pathlib  # noqa: E402

import numpy as np  # noqa: E402

from benchmarks.jsonl import emit  # noqa: E402
from benchmarks.timing import Stats, require_repeats, time_runs  # noqa: E402
from sato_jax.cli_help import DefaultsHelpFormatter  # noqa: E402
from sato_jax.eval.metrics import mesh_metrics  # noqa: E402
from sato_jax.eval.unwrap import unwrap, unwrap_distortion  # noqa: E402
from sato_jax.mesh import Mesh, load_mesh  # noqa: E402

SHARED = pathlib.Path(
    os.environ.get("SATO_SHARED_MESHES", pathlib.Path(__file__).resolve().parents[2] / "shared" / "meshes")
)


def _timed(fn, repeats: int) -> tuple[Stats, object]:
    """One untimed call (first calls pay for imports and caches), then ``repeats`` timed ones:
    (wall-clock seconds median / min / max, the last result)."""
    runs = time_runs(fn, repeats)
    return runs.wall_stats, runs.result


def _sphere(subdivisions: int) -> Mesh:
    import trimesh

    ico = trimesh.creation.icosphere(subdivisions=subdivisions)
    faces = np.full((len(ico.faces), 4), -1, dtype=np.int64)
    faces[:, :3] = ico.faces
    return Mesh(np.asarray(ico.vertices), faces, None)


def _mesh(name: str, fallback_subdivisions: int) -> tuple[str, Mesh]:
    path = SHARED / name
    if path.is_file():
        return name, load_mesh(path)
    return f"icosphere{fallback_subdivisions}", _sphere(fallback_subdivisions)


def bench_metrics(repeats: int) -> None:
    """Target: a pair of 10K-face meshes, 100K points each, < 2 s on one core."""
    name, mesh = _mesh("bob_tri.obj", 5)
    noisy = Mesh(mesh.vertices + np.random.default_rng(0).normal(0, 1e-3, mesh.vertices.shape), mesh.faces)
    seconds, got = _timed(lambda: mesh_metrics(noisy, mesh, num_points=100_000, seed=0), repeats)
    emit(
        bench="metrics_pair",
        mesh=name,
        faces=mesh.num_faces,
        points=100_000,
        **seconds.fields("seconds", 4),
        target_seconds=2.0,
        meets_target=seconds.median < 2.0,
        repeats=repeats,
        **{k: round(v, 6) for k, v in got.as_dict().items()},
    )
    path = SHARED / "bob_tri.obj"
    if path.is_file():
        seconds, _ = _timed(
            lambda: mesh_metrics(load_mesh(path), load_mesh(path), num_points=100_000), repeats
        )
        emit(
            bench="metrics_pair_with_obj_loading",
            mesh=name,
            **seconds.fields("seconds", 4),
            repeats=repeats,
        )


def bench_sampling_floor(seeds: int) -> None:
    """Same mesh against itself with independent 100K samples: the protocol's floor."""
    for filename, sub in (("spot_triangulated.obj", 4), ("bob_tri.obj", 5)):
        name, mesh = _mesh(filename, sub)
        runs = [mesh_metrics(mesh, mesh, num_points=100_000, seed=s).as_dict() for s in range(seeds)]
        stats = {}
        for key in ("nc", "cd", "hd", "f1"):
            vals = np.array([r[key] for r in runs])
            stats[key] = round(float(vals.mean()), 6)
            stats[f"{key}_std"] = round(float(vals.std()), 6)
        emit(bench="sampling_floor", mesh=name, faces=mesh.num_faces, points=100_000, seeds=seeds, **stats)


def bench_unwrap(repeats: int) -> None:
    for filename, sub in (("spot_triangulated.obj", 4), ("spot_quadrangulated.obj", 4), ("bob_tri.obj", 5)):
        name, mesh = _mesh(filename, sub)
        for backend in ("lscm", "xatlas"):
            seconds, layout = _timed(lambda mesh=mesh, backend=backend: unwrap(mesh, backend), repeats)
            got = unwrap_distortion(mesh, layout).as_dict()
            emit(
                bench="unwrap",
                mesh=name,
                backend=backend,
                faces=mesh.num_faces,
                islands=layout.num_islands,
                charts=layout.num_charts,
                **seconds.fields("seconds", 4),
                repeats=repeats,
                **{k: (round(v, 4) if isinstance(v, float) else v) for k, v in got.items()},
            )


def bench_artist_uv() -> None:
    """The files' own (artist) UV layouts, scored the same way: the paper's Ground Truth row."""
    from sato_jax.eval.distortion import artist_uv_distortion

    for filename in ("spot_triangulated.obj", "bob_tri.obj", "avocado.obj", "makehuman_hair_bob01.obj"):
        if (SHARED / filename).is_file():
            got = artist_uv_distortion(SHARED / filename).as_dict()
            emit(
                bench="artist_uv",
                mesh=filename,
                **{k: (round(v, 4) if isinstance(v, float) else v) for k, v in got.items()},
            )


def bench_tokenizer_roundtrip() -> None:
    """encode → decode (512^3 quantization, repaired winding) against the original: the
    tokenizer's own cost on the metrics, next to the sampling floor of the same mesh."""
    from sato_jax.tokenizer import decode, encode

    for filename, mode in (("spot_triangulated.obj", "tri"), ("spot_quadrangulated.obj", "quad")):
        if not (SHARED / filename).is_file():
            continue
        mesh = load_mesh(SHARED / filename)
        tokens = encode(mesh.vertices, mesh.faces, mode=mode, face_island=mesh.face_island)
        decoded = decode(tokens, mode=mode).to_mesh(repair=True)
        got = mesh_metrics(decoded, mesh, num_points=100_000, seed=0).as_dict()
        uv = unwrap_distortion(decoded, unwrap(decoded)).as_dict()
        emit(
            bench="tokenizer_roundtrip",
            mesh=filename,
            mode=mode,
            tokens=int(len(tokens)),
            faces=decoded.num_faces,
            islands=int(len(np.unique(decoded.face_island))),
            **{k: round(v, 6) for k, v in got.items()},
            **{
                f"uv_{k}": round(uv[k], 4)
                for k in ("l2_stretch", "area_distortion", "angle_distortion", "sym_dirichlet")
            },
        )


def bench_render(repeats: int) -> None:
    import tempfile

    from sato_jax.eval.pictures import mesh_grid, save_png

    name, mesh = _mesh("spot_quadrangulated.obj", 4)
    with tempfile.TemporaryDirectory() as tmp:
        seconds, _ = _timed(
            lambda: save_png(
                mesh_grid([mesh, mesh], ["pred", "gt"], ("front", "side", "iso"), 400),
                pathlib.Path(tmp) / "x.png",
            ),
            repeats,
        )
    emit(
        bench="render_grid",
        mesh=name,
        faces=mesh.num_faces,
        panels=6,
        panel_px=400,
        **seconds.fields("seconds", 3),
        repeats=repeats,
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m benchmarks.eval",
        description=__doc__.split("\n\n")[0],
    )
    parser.add_argument(
        "--repeats",
        type=int,
        default=5,
        help="timed runs per measurement, >= 3, after one untimed run (median, min, max reported)",
    )
    parser.add_argument("--seeds", type=int, default=5, help="independent seeds for the sampling floor")
    parser.add_argument("--quick", action="store_true", help="only the metric-speed benchmark")
    args = parser.parse_args(argv)
    require_repeats(parser, args.repeats)
    bench_metrics(args.repeats)
    if not args.quick:
        bench_sampling_floor(args.seeds)
        bench_unwrap(args.repeats)
        bench_artist_uv()
        bench_tokenizer_roundtrip()
        bench_render(args.repeats)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
