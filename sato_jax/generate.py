"""``python -m sato_jax.generate --checkpoint WORKDIR --input MESH_OR_POINTS --out OUT.obj [...]``.

Samples the condition point cloud from a mesh (or reads points + normals from a PLY cloud / NPY
[P, 6]), generates token sequences with the cached, grammar-masked sampler, decodes them in the
chosen mode (``tri`` or ``quad``) with orientation repair and writes OBJ (quads kept, ``g island_K``
groups, ``vt`` + ``f v/vt`` from each island unwrapped by LSCM and packed into [0, 1]^2), or GLB /
PLY (triangulated; TEXCOORD_0 / s,t and a per-vertex island id) by the output's extension. With
``--best-of K`` it draws K sequences per written mesh and keeps the one whose surface is nearest to the
input cloud (``sato_jax.sampling.rerank``). Prints faces, tokens and tokens/s per run. Any missing or incompatible checkpoint or input is one clear error line.
"""

from __future__ import annotations

import argparse
import dataclasses
import pathlib
import sys

import numpy as np

from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.mesh import MESH_SUFFIXES, OUTPUT_SUFFIXES, Mesh, has_area, output_path_problem, write_mesh
from sato_jax.training.checkpoint_noise import quiet_checkpoint_io


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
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
    p.add_argument(
        "--num-samples", type=int, default=1, help="meshes written, all drawn in one batch (default 1)"
    )
    p.add_argument(
        "--best-of",
        type=int,
        default=1,
        metavar="K",
        help="draw K sequences per written mesh (all in one batch) and keep the one whose decoded "
        "surface is nearest to the input point cloud (symmetric Chamfer distance; reads only the input) "
        "(default 1: no selection)",
    )
    p.add_argument(
        "--temperature",
        type=float,
        default=None,
        help="softmax temperature; 0 = greedy (default: the config's sampling.temperature, 0.5 = the paper's)",
    )
    p.add_argument(
        "--top-k",
        type=int,
        default=None,
        help="keep the k most likely tokens (default: the config's sampling.top_k, 0 = off)",
    )
    p.add_argument(
        "--top-p",
        type=float,
        default=None,
        help="nucleus sampling mass in (0, 1] (default: the config's sampling.top_p, 1 = off)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="random seed of the condition points and the sampler, in [0, 2^32) (default 0)",
    )
    p.add_argument(
        "--max-tokens",
        type=int,
        default=None,
        help="token budget after BOS, EOS included (default: the config's sampling.max_tokens, or if 0 "
        "the longest sequence a mesh the data filters accept can have: 1 + 9 x data.filters.max_faces "
        "faces counted as triangles, the tokenizer's worst case of 9 tokens per triangle); sampling stops "
        "at EOS, the grammar forces EOS only at the budget and rows that hit it are reported",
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
        default=None,
        metavar="W|W0,W1,...",
        help="sliding attention windows. Default: what each depth saw in training, ceil(model.window / "
        "(k1...kd)) tokens at depth d. W: the same rule for a W-token outer window; 0: no window (the "
        "cache then grows with the output); W0,W1,...: one window per depth in that depth's tokens",
    )
    p.add_argument(
        "--grammar",
        action=argparse.BooleanOptionalAction,
        default=None,
        help="mask every token the token grammar rejects (default: the config's sampling.grammar, on); "
        "--no-grammar: the paper's discard-only decoding: any real token may be sampled (BOS and PAD "
        "excepted) and is fed back, and the detokenizer discards the invalid ones",
    )
    p.add_argument(
        "--chunk-tokens",
        type=int,
        default=256,
        help="tokens per jitted chunk between progress updates; at most the budget rounded up to 256 "
        "(a chunk runs all its steps) (default 256)",
    )
    p.add_argument(
        "--fast-compile",
        action="store_true",
        help="compile the sampling loop with XLA backend optimization level 0: starts faster, steps slower "
        "(short runs, tests)",
    )
    p.add_argument(
        "--no-texcoords",
        action="store_true",
        help="write the island ids only, without per-island UV coordinates (vt / TEXCOORD_0)",
    )
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def output_paths(out: str, count: int) -> list[pathlib.Path]:
    path = pathlib.Path(out)
    if count == 1:
        return [path]
    return [path.with_name(f"{path.stem}_{i}{path.suffix}") for i in range(count)]


def parse_window(text: str | None, shortening) -> str | tuple | None:
    """``--window`` → ``make_cache_spec``'s ``sliding_window`` ("model" when not given)."""
    from sato_jax.sampling.cache import trained_windows

    if text is None:
        return "model"
    try:
        values = [int(v) for v in text.split(",")]
    except ValueError:
        raise ValueError(
            f"--window {text}: expected an integer or one integer per depth, comma-separated"
        ) from None
    if any(v < 0 for v in values):
        raise ValueError(f"--window {text}: windows must be >= 0 (0 = no window)")
    if len(values) == 1:
        return trained_windows(shortening, values[0]) if values[0] else None
    if len(values) != len(shortening) + 1:
        raise ValueError(
            f"--window {text}: the model has {len(shortening) + 1} depths, got {len(values)} windows"
        )
    return tuple(v or None for v in values)


def budget_note(ended: bool, hit_budget: bool, max_tokens: int) -> str:
    """The per-sample remark on a row whose end the token budget decided ('' otherwise)."""
    if not hit_budget:
        return ""
    if not ended:
        return f" (no EOS: hit the token budget of {max_tokens})"
    return f" (hit the token budget of {max_tokens}: the grammar forced EOS)"


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


@dataclasses.dataclass(frozen=True)
class Settings:
    """What one generation uses: the flags given, the checkpoint config's values for the rest."""

    mode: str  # "tri" | "quad"
    uv: bool
    num_points: int
    max_tokens: int  # tokens after BOS, EOS included
    temperature: float
    top_k: int
    top_p: float
    grammar: bool


# The flags that resolve_settings reads, named as its keywords (a None flag: the config's value).
SETTING_FLAGS = ("mode", "uv", "num_points", "max_tokens", "temperature", "top_k", "top_p", "grammar")


def resolve_settings(
    cfg,
    *,
    mode=None,
    uv=None,
    num_points=None,
    max_tokens=None,
    temperature=None,
    top_k=None,
    top_p=None,
    grammar=None,
) -> Settings:
    """Settings from the given values, each None (or a 0 num_points) taken from the config."""
    from sato_jax.sampling.config import resolve_max_tokens

    sampling = cfg.sampling
    return Settings(
        mode=mode or cfg.data.mode,
        uv=cfg.data.uv if uv is None else bool(uv),
        num_points=num_points or cfg.data.num_points,
        # a given 0 means what the config's 0 means: the data filters' longest sequence
        max_tokens=resolve_max_tokens(
            sampling if max_tokens is None else dataclasses.replace(sampling, max_tokens=int(max_tokens)),
            cfg.data,
        ),
        temperature=sampling.temperature if temperature is None else float(temperature),
        top_k=sampling.top_k if top_k is None else int(top_k),
        top_p=sampling.top_p if top_p is None else float(top_p),
        grammar=sampling.grammar if grammar is None else bool(grammar),
    )


def condition_points(path, cfg, settings: Settings, seed: int, warn=None) -> np.ndarray:
    """(P, 6) float32 condition points of ``path`` (a mesh or a cloud, see ``load_condition_points``).
    Raises ConditionInputError naming the file when it is unusable or has fewer points than the
    model's encoder needs."""
    from sato_jax.sampling.condition import ConditionInputError, load_condition_points

    extra = {} if warn is None else {"warn": warn}
    points = load_condition_points(path, settings.num_points, seed=seed, **extra)
    enc = cfg.model.encoder
    if enc.query_sampling != "learned" and len(points) < enc.num_latents:
        raise ConditionInputError(
            f"{path}: {len(points)} points, the model's encoder needs at least {enc.num_latents}"
        )
    return points


@dataclasses.dataclass(frozen=True)
class Sample:
    """One written mesh: the decoded ``mesh`` of batch row ``row`` (its ``tokens``, ``decoded``
    report); with best-of K, ``draw`` is the kept draw and ``distances`` the K Chamfer distances."""

    mesh: Mesh
    tokens: np.ndarray
    decoded: object  # sato_jax.tokenizer.decode.DecodedMesh
    row: int
    draw: int = 0
    distances: tuple = ()
    ended: bool = True
    hit_budget: bool = False


@dataclasses.dataclass(frozen=True)
class Samples:
    """``sample_meshes``' result: one Sample per written mesh and the sampler's Generation."""

    samples: list
    result: object  # sato_jax.sampling.sampler.Generation
    draws: int

    @property
    def tokens_per_second(self) -> float:
        return self.result.generated_tokens / max(self.result.seconds, 1e-9)


def sample_meshes(
    cfg,
    params,
    points: np.ndarray,
    settings: Settings,
    *,
    num_samples: int = 1,
    best_of: int = 1,
    seed: int = 0,
    window="model",
    chunk_tokens: int = 256,
    progress: bool = False,
    compiler_options: dict | None = None,
    on_chunk=None,
) -> Samples:
    """Draw ``num_samples x best_of`` sequences for ``points`` [P, 6] in one batch, decode them
    with orientation repair, and keep per written mesh the draw nearest to the input cloud (best
    of K). ``on_chunk``: see ``Sampler.generate`` (progress, early stop). Raises ValueError for
    settings the sampler rejects."""
    from sato_jax.sampling.rerank import pick_nearest
    from sato_jax.sampling.sampler import Sampler
    from sato_jax.tokenizer import decode

    # Row c * N + s is draw c of written mesh s: draw 0 of each mesh is the row --best-of 1 samples.
    draws = num_samples * best_of
    batch = np.broadcast_to(points, (draws, *points.shape))
    result = Sampler(cfg.model).generate(
        params,
        batch,
        temperature=settings.temperature,
        top_k=settings.top_k,
        top_p=settings.top_p,
        max_tokens=settings.max_tokens,
        seed=seed,
        uv=settings.uv,
        sliding_window=window,
        chunk_tokens=chunk_tokens,
        use_grammar=settings.grammar,
        progress=progress,
        compiler_options=compiler_options,
        on_chunk=on_chunk,
    )
    decoded_rows = [decode(result.tokens[r, : result.lengths[r]], mode=settings.mode) for r in range(draws)]
    meshes = [d.to_mesh(repair=True) for d in decoded_rows]
    samples = []
    for s in range(num_samples):
        i, c, distances = s, 0, ()
        if best_of > 1:
            rows = range(s, draws, num_samples)
            c, distances = pick_nearest(points[:, :3], [meshes[r] for r in rows], seed=seed)
            i = rows[c]
        samples.append(
            Sample(
                mesh=meshes[i],
                tokens=result.tokens[i, : result.lengths[i]],
                decoded=decoded_rows[i],
                row=i,
                draw=c,
                distances=tuple(distances),
                ended=bool(result.ended[i]),
                hit_budget=bool(result.hit_budget[i]),
            )
        )
    return Samples(samples, result, draws)


def face_summary(sample: Sample, suffix: str) -> str:
    """ "F faces (T tri, Q quad)" as the file of ``suffix`` holds them (GLB / PLY are triangulated)."""
    mesh = sample.mesh
    quads = int((mesh.faces[:, 3] >= 0).sum()) if mesh.num_faces else 0
    if suffix.lower() == ".obj" or not quads:
        return f"{mesh.num_faces} faces ({mesh.num_faces - quads} tri, {quads} quad)"
    # GLB / PLY hold triangles only: say so rather than claim quads
    return (
        f"{mesh.num_faces + quads} faces ({mesh.num_faces + quads} tri, 0 quad; "
        f"{suffix.lower()[1:].upper()} is triangulated: {quads} decoded quads split)"
    )


def write_sample(
    path, sample: Sample, header: str, max_tokens: int, *, texcoords: bool = True, best_of: int = 1
) -> str:
    """Write ``sample`` to ``path`` (by suffix, see ``write_mesh``) → the line the CLI prints for it
    (``max_tokens``: the budget it was drawn with, named when it ended the row)."""
    path = pathlib.Path(path)
    mesh = sample.mesh
    write_mesh(path, mesh, header, uvs=texcoords)
    islands = len(np.unique(mesh.face_island)) if mesh.num_faces else 0
    choice = ""
    if best_of > 1:
        shown = ", ".join("none" if not np.isfinite(d) else f"{d:.4f}" for d in sample.distances)
        choice = f"; best of {best_of}: draw {sample.draw}, Chamfer to the input {shown}"
    texture = "no UVs" if not texcoords or not mesh.num_faces else "UVs"
    return (
        f"{path}: {face_summary(sample, path.suffix)}, "
        f"{mesh.num_vertices} vertices, {islands} islands ({texture}), {len(sample.tokens)} tokens"
        f"{budget_note(sample.ended, sample.hit_budget, max_tokens)}, {sample.decoded.tokens_discarded} discarded{choice}"
    )


def sampling_flag_problem(args) -> str | None:
    """The first sampling flag given a value the sampler refuses, said as the flag (before the
    checkpoint loads); None when all are fine. The rules are the sampler's own
    (``sampling.config.check_sampling_values`` / ``check_seed``); ``--max-tokens 0`` is the filters' budget."""
    from sato_jax.sampling.config import check_sampling_values, check_seed

    for name in ("max_tokens", "temperature", "top_k", "top_p"):
        value = getattr(args, name)
        if value is None:
            continue
        try:
            check_sampling_values(**{name: value}, min_max_tokens=0)
        except ValueError as err:
            return f"--{name.replace('_', '-')} {value}: {err}"
    try:
        check_seed(args.seed)
    except ValueError as err:
        return f"--{err}"
    return None


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if pathlib.Path(args.out).suffix.lower() not in OUTPUT_SUFFIXES:
        return _fail(f"--out {args.out}: unsupported output type (use {', '.join(OUTPUT_SUFFIXES)})")
    if args.num_samples < 1:
        return _fail(f"--num-samples must be >= 1, got {args.num_samples}")
    for path in output_paths(args.out, args.num_samples):  # OUT_0, OUT_1, ... each
        problem = output_path_problem(str(path))
        if problem:  # said before the checkpoint is loaded and the samples drawn
            return _fail(f"--out {path}: {problem}")
    problem = sampling_flag_problem(args)
    if problem:
        return _fail(problem)
    if args.best_of < 1:
        return _fail(f"--best-of must be >= 1, got {args.best_of}")
    if args.chunk_tokens < 1:
        return _fail(f"--chunk-tokens must be >= 1, got {args.chunk_tokens}")
    if args.num_points is not None and args.num_points < 1:
        return _fail(
            f"--num-points must be >= 1, got {args.num_points} (leave it out for the config's data.num_points)"
        )

    from sato_jax.sampling.checkpoint import InferenceCheckpointError, load_params_for_inference
    from sato_jax.sampling.condition import ConditionInputError

    try:
        with quiet_checkpoint_io():
            cfg, params = load_params_for_inference(args.checkpoint, args.step)
    except InferenceCheckpointError as err:
        return _fail(str(err))
    settings = resolve_settings(cfg, **{name: getattr(args, name) for name in SETTING_FLAGS})
    try:
        window = parse_window(args.window, cfg.model.shortening)
    except ValueError as err:
        return _fail(str(err))
    try:
        points = condition_points(args.input, cfg, settings, args.seed)
    except ConditionInputError as err:
        return _fail(str(err))
    try:
        got = sample_meshes(
            cfg,
            params,
            points,
            settings,
            num_samples=args.num_samples,
            best_of=args.best_of,
            seed=args.seed,
            window=window,
            chunk_tokens=args.chunk_tokens,
            progress=not args.no_progress and sys.stderr.isatty(),  # no bar frames in a redirected log
            compiler_options={"xla_backend_optimization_level": 0} if args.fast_compile else None,
        )
    except ValueError as err:
        return _fail(str(err))
    result, draws, max_tokens = got.result, got.draws, settings.max_tokens
    for s, (path, sample) in enumerate(zip(output_paths(args.out, args.num_samples), got.samples)):
        draw = f" draw={sample.draw}/{args.best_of}" if args.best_of > 1 else ""
        header = (
            f"sato_jax generate: {args.input} mode={settings.mode} seed={args.seed} sample={s}{draw} "
            f"tokens={len(sample.tokens)}"
        )
        texcoords = not args.no_texcoords
        try:
            print(write_sample(path, sample, header, max_tokens, texcoords=texcoords, best_of=args.best_of))
        except OSError as err:  # a full disk, a folder removed under the run: the samples are lost
            return _fail(f"--out {path}: cannot write it ({err.strerror or err})")
        if not sample.mesh.num_faces:
            print(f"warning: {path}: no faces (the sequence decoded to none)", file=sys.stderr)
        elif not has_area(sample.mesh.vertices, sample.mesh.faces):
            print(f"warning: {path}: all {sample.mesh.num_faces} faces have zero area", file=sys.stderr)
    print(
        f"generated {draws} sequence(s): {result.generated_tokens} tokens in {result.seconds:.2f} s "
        f"= {got.tokens_per_second:.1f} tokens/s (batch {draws}; prefill + compile {result.compile_seconds:.1f} s)"
    )
    hit = int(result.hit_budget.sum())
    if hit:
        print(
            f"warning: {hit} of {draws} sequence(s) hit the token budget of {max_tokens} and may be "
            "cut short; raise --max-tokens (or the config's sampling.max_tokens)",
            file=sys.stderr,
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
