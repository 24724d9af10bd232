"""``python -m sato_jax.generate --checkpoint WORKDIR --input MESH_OR_POINTS --out OUT.obj [...]``.

Samples the condition point cloud from a mesh (or reads points + normals from a PLY cloud / NPY
[P, 6]), generates token sequences with the cached, grammar-masked sampler, decodes them in the
chosen mode (``tri`` or ``quad``) with orientation repair and writes OBJ (quads kept, one
``g island_K`` group per UV island), or GLB / PLY by the output's extension. Prints faces, tokens
and tokens/s per run. Any missing or incompatible checkpoint or input is one clear error line.
"""

from __future__ import annotations

import argparse
import contextlib
import pathlib
import sys

import numpy as np

from sato_jax.mesh import MESH_SUFFIXES, OUTPUT_SUFFIXES, write_mesh


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m sato_jax.generate",
        description="Generate meshes from a trained SATO checkpoint, conditioned on a point cloud.",
    )
    p.add_argument(
        "--checkpoint", required=True, metavar="WORKDIR", help="training workdir (config.yaml + checkpoints/)"
    )
    p.add_argument(
        "--step", type=int, default=None, help="checkpoint step to load (default: the newest complete one)"
    )
    p.add_argument(
        "--input",
        required=True,
        metavar="MESH_OR_POINTS",
        help=f"mesh to sample the condition from ({'/'.join(MESH_SUFFIXES)}), or a point cloud: "
        ".npy [P, 6] xyz+normal or a .ply with nx/ny/nz",
    )
    p.add_argument(
        "--out",
        required=True,
        help=f"output mesh path ({'/'.join(OUTPUT_SUFFIXES)}); with "
        "--num-samples N > 1, files OUT_0, OUT_1, ... are written",
    )
    p.add_argument(
        "--mode", choices=["tri", "quad"], default=None, help="decode mode (default: the config's data.mode)"
    )
    p.add_argument("--num-samples", type=int, default=1, help="sequences generated in one batch (default 1)")
    p.add_argument(
        "--temperature",
        type=float,
        default=0.5,
        help="softmax temperature; 0 = greedy (default 0.5, the paper's)",
    )
    p.add_argument("--top-k", type=int, default=0, help="keep the k most likely tokens (default 0 = off)")
    p.add_argument(
        "--top-p", type=float, default=1.0, help="nucleus sampling mass in (0, 1] (default 1 = off)"
    )
    p.add_argument(
        "--seed", type=int, default=0, help="random seed of the condition points and the sampler (default 0)"
    )
    p.add_argument(
        "--max-tokens",
        type=int,
        default=None,
        help="tokens to generate after BOS, EOS included (default: the model's window); every "
        "sequence ends with EOS within it",
    )
    p.add_argument(
        "--uv",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="allow UV-island markers (default: the config's data.uv)",
    )
    p.add_argument(
        "--num-points",
        type=int,
        default=None,
        help="condition points (default: the config's data.num_points)",
    )
    p.add_argument(
        "--window",
        type=int,
        default=None,
        help="sliding attention window in each depth's tokens (default: model.window; 0 = no window)",
    )
    p.add_argument(
        "--chunk-tokens",
        type=int,
        default=256,
        help="tokens per jitted chunk between progress updates (default 256)",
    )
    p.add_argument(
        "--fast-compile",
        action="store_true",
        help="compile the sampling loop with XLA backend optimization level 0: starts faster, steps slower "
        "(short runs, tests)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def output_paths(out: str, count: int) -> list[pathlib.Path]:
    path = pathlib.Path(out)
    if count == 1:
        return [path]
    return [path.with_name(f"{path.stem}_{i}{path.suffix}") for i in range(count)]


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


def _closed_loop_callback(unraisable) -> bool:
    err = unraisable.exc_value
    return isinstance(err, RuntimeError) and "Event loop is closed" in str(err)


@contextlib.contextmanager
def quiet_checkpoint_io():
    """Orbax / TensorStore speak through absl and Python logging (warnings about optional metadata
    files) and, after a failed read, through tracebacks of callbacks into a closed asyncio loop:
    while loading, only errors are logged, and those closed-loop callbacks are dropped for the rest
    of the run, so a damaged checkpoint is the CLI's one error line."""
    import logging

    from absl import logging as absl_logging

    verbosity = absl_logging.get_verbosity()
    loggers = [logging.getLogger(name) for name in ("absl", "orbax", "asyncio", "tensorstore")]
    levels = [lg.level for lg in loggers]
    absl_logging.set_verbosity(absl_logging.ERROR)
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    previous = sys.unraisablehook
    sys.unraisablehook = lambda u: None if _closed_loop_callback(u) else previous(u)
    try:
        yield
    finally:
        absl_logging.set_verbosity(verbosity)
        for lg, level in zip(loggers, levels):
            lg.setLevel(level)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if pathlib.Path(args.out).suffix.lower() not in OUTPUT_SUFFIXES:
        return _fail(f"--out {args.out}: unsupported output type (use {', '.join(OUTPUT_SUFFIXES)})")
    if args.num_samples < 1:
        return _fail(f"--num-samples must be >= 1, got {args.num_samples}")

    from sato_jax.sampling.checkpoint import InferenceCheckpointError, load_params_for_inference
    from sato_jax.sampling.condition import ConditionInputError, load_condition_points
    from sato_jax.sampling.sampler import Sampler
    from sato_jax.tokenizer import decode

    try:
        with quiet_checkpoint_io():
            cfg, params = load_params_for_inference(args.checkpoint, args.step)
    except InferenceCheckpointError as err:
        return _fail(str(err))
    mode = args.mode or cfg.data.mode
    uv = cfg.data.uv if args.uv is None else args.uv
    num_points = args.num_points or cfg.data.num_points
    max_tokens = args.max_tokens if args.max_tokens is not None else cfg.model.window
    window = cfg.model.window if args.window is None else (args.window or None)
    try:
        points = load_condition_points(args.input, num_points, seed=args.seed)
    except ConditionInputError as err:
        return _fail(str(err))
    enc = cfg.model.encoder
    if enc.query_sampling != "learned" and len(points) < enc.num_latents:
        return _fail(
            f"{args.input}: {len(points)} points, the model's encoder needs at least {enc.num_latents}"
        )
    batch = np.broadcast_to(points, (args.num_samples, *points.shape))
    try:
        result = Sampler(cfg.model).generate(
            params,
            batch,
            temperature=args.temperature,
            top_k=args.top_k,
            top_p=args.top_p,
            max_tokens=max_tokens,
            seed=args.seed,
            uv=uv,
            sliding_window=window,
            chunk_tokens=args.chunk_tokens,
            progress=not args.no_progress and sys.stderr.isatty(),  # no bar frames in a redirected log
            compiler_options={"xla_backend_optimization_level": 0} if args.fast_compile else None,
        )
    except ValueError as err:
        return _fail(str(err))
    rate = result.generated_tokens / max(result.seconds, 1e-9)
    for i, path in enumerate(output_paths(args.out, args.num_samples)):
        tokens = result.tokens[i, : result.lengths[i]]
        decoded = decode(tokens, mode=mode)
        mesh = decoded.to_mesh(repair=True)
        quads = int((mesh.faces[:, 3] >= 0).sum()) if mesh.num_faces else 0
        islands = len(np.unique(mesh.face_island)) if mesh.num_faces else 0
        header = (
            f"sato_jax generate: {args.input} mode={mode} seed={args.seed} sample={i} tokens={len(tokens)}"
        )
        write_mesh(path, mesh, header)
        print(
            f"{path}: {mesh.num_faces} faces ({mesh.num_faces - quads} tri, {quads} quad), "
            f"{mesh.num_vertices} vertices, {islands} islands, {len(tokens)} tokens"
            f"{'' if result.ended[i] else ' (no EOS: hit --max-tokens)'}, "
            f"{decoded.tokens_discarded} discarded"
        )
    print(
        f"generated {args.num_samples} sequence(s): {result.generated_tokens} tokens in {result.seconds:.2f} s "
        f"= {rate:.1f} tokens/s (batch {args.num_samples}; prefill + compile {result.compile_seconds:.1f} s)"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
