"""What the page's buttons do, as plain functions of files and options (no Gradio here).

Each action runs the code of a command line, never a second copy of it: generation is
``sato_jax.generate``'s ``condition_points`` / ``sample_meshes`` / ``write_sample``; the metrics are
``evaluate``'s ``evaluate_pair`` (100K samples per mesh, CD / HD / NC / F1); the UV picture is
``render --uv``'s ``render_meshes``; the Tokenize tab's rows are ``python -m sato_jax.tokenizer``'s
``tokenize_file``. A bad upload raises :class:`DemoInputError` with one line that names the file
and what is wrong; the page shows that line and keeps serving.
"""

from __future__ import annotations

import dataclasses
import pathlib
import threading
import time
from collections.abc import Callable

import numpy as np

from sato_jax import generate as generate_cli
from sato_jax import render as render_cli
from sato_jax.data.filters import face_count
from sato_jax.eval.report import EvalOptions, evaluate_pair
from sato_jax.evaluate import strict_record
from sato_jax.mesh import MESH_SUFFIXES, Mesh, MeshLoadError, load_mesh, normalize_vertices, write_mesh
from sato_jax.sampling.condition import POINT_SUFFIXES, ConditionInputError
from sato_jax.sampling.config import check_seed
from sato_jax.tokenizer import decode, encode
from sato_jax.tokenizer.cli import tokenize_file
from sato_jax.training.checkpoint_noise import quiet_checkpoint_io

from . import views

INPUT_SUFFIXES = tuple(sorted(set(MESH_SUFFIXES + POINT_SUFFIXES)))
CHUNK_TOKENS = 128  # tokens per jitted chunk: one progress update each (the CLI's is 256)
METRIC_KEYS = ("cd", "hd", "nc", "f1")


class DemoInputError(ValueError):
    """An upload or option the page cannot use; the message is the one line the page shows."""


@dataclasses.dataclass
class LoadedModel:
    """The checkpoint the server loaded once: config, params, and which sampler programs this
    process has compiled (keys of :func:`compile_key`), so the page can say when it compiles."""

    workdir: str
    cfg: object
    params: object
    compiled: set = dataclasses.field(default_factory=set)
    lock: threading.Lock = dataclasses.field(default_factory=threading.Lock)

    @property
    def default_max_tokens(self) -> int:
        return generate_cli.resolve_settings(self.cfg).max_tokens


def load_model(workdir: str, step: int | None = None) -> LoadedModel:
    """Restore WORKDIR's params as ``generate`` does; raises InferenceCheckpointError (one line)."""
    from sato_jax.sampling.checkpoint import load_params_for_inference

    with quiet_checkpoint_io():
        cfg, params = load_params_for_inference(workdir, step)
    return LoadedModel(workdir, cfg, params)


@dataclasses.dataclass(frozen=True)
class GenerateOptions:
    """The Generate tab's options; None = the checkpoint config's value."""

    mode: str | None = None  # "tri" | "quad"
    uv: bool | None = None
    temperature: float | None = None
    top_p: float | None = None
    best_of: int = 1
    max_tokens: int | None = None
    seed: int = 0


@dataclasses.dataclass(frozen=True)
class GenerateResult:
    """Files written for one generation (None where there is nothing to show) and its text."""

    obj: pathlib.Path  # the download: OBJ with quads, g island_K groups, vt per island
    glb: pathlib.Path | None  # the download: triangulated GLB with TEXCOORD_0 (None when empty)
    input_view: pathlib.Path  # GLB of the input (mesh or cloud) in the token frame
    output_view: pathlib.Path | None  # GLB of the generated mesh coloured by island
    uv_picture: pathlib.Path | None  # render --uv of the OBJ
    message: str  # what was generated, as the CLI says it, and how fast
    metrics: dict | None  # evaluate's record against the input mesh (None for a cloud input)
    faces: int
    tokens: int
    stopped: bool


def _check_upload(path) -> pathlib.Path:
    if path is None or str(path) == "":
        raise DemoInputError("no file: upload a mesh or a point cloud first")
    path = pathlib.Path(path)
    if not path.is_file():
        raise DemoInputError(f"{path.name}: the upload did not arrive (no such file)")
    if path.suffix.lower() not in INPUT_SUFFIXES:
        raise DemoInputError(
            f"{path.name}: unsupported file type {path.suffix.lower() or '(none)'!r} "
            f"(supported: {', '.join(INPUT_SUFFIXES)})"
        )
    if path.stat().st_size == 0:
        raise DemoInputError(f"{path.name}: the file is empty")
    return path


def load_input_mesh(path: pathlib.Path, cfg) -> Mesh | None:
    """The uploaded mesh (None for a point cloud: .npy, or a .ply without faces), refused past the
    data filters' face limit (``data.filters.max_faces``, counted as the filters count)."""
    if path.suffix.lower() == ".npy":
        return None
    try:
        mesh = load_mesh(path)
    except MeshLoadError as err:
        if path.suffix.lower() == ".ply" and "no faces" in str(err):
            return None  # a PLY point cloud
        raise DemoInputError(f"{path.name}: {str(err).removeprefix(f'{path}: ')}") from None
    filters = cfg.data.filters
    count = face_count(mesh.faces, filters.count_faces_as)
    if count > filters.max_faces:
        raise DemoInputError(
            f"{path.name}: {count} {filters.count_faces_as}, past the model's face limit of "
            f"{filters.max_faces} (data.filters.max_faces): the model never saw a mesh that large"
        )
    return mesh


def compile_key(draws: int, settings) -> tuple:
    """What selects the sampler's compiled programs in a demo request (batch, budget, flags)."""
    filters = settings.top_k > 0 or settings.top_p < 1
    return draws, settings.max_tokens, settings.uv, filters, settings.grammar


ProgressFn = Callable[[float, str], None]


def run_generate(
    model: LoadedModel,
    path,
    options: GenerateOptions,
    out_dir: pathlib.Path,
    progress: ProgressFn = lambda fraction, text: None,
    stop: threading.Event | None = None,
    warn: Callable[[str], None] = lambda line: None,
) -> GenerateResult:
    """Generate one mesh for the uploaded file into ``out_dir``. ``progress(fraction, text)`` is
    called before sampling (saying when it compiles) and after every chunk; setting ``stop`` ends
    the sampling and keeps the tokens made. Raises DemoInputError for a bad upload or option."""
    path = _check_upload(path)
    cfg = model.cfg
    if options.best_of < 1:
        raise DemoInputError(f"best of K must be >= 1, got {options.best_of}")
    if options.max_tokens is not None and options.max_tokens < 1:
        raise DemoInputError(f"the token budget must be >= 1, got {options.max_tokens}")
    try:
        check_seed(options.seed)  # before the points are sampled with it (NumPy refuses a negative one)
    except ValueError as err:
        raise DemoInputError(str(err)) from None
    settings = generate_cli.resolve_settings(
        cfg,
        mode=options.mode,
        uv=options.uv,
        max_tokens=options.max_tokens,
        temperature=options.temperature,
        top_p=options.top_p,
    )
    input_mesh = load_input_mesh(path, cfg)
    try:
        points = generate_cli.condition_points(path, cfg, settings, options.seed, warn=warn)
    except ConditionInputError as err:
        raise DemoInputError(str(err).replace(str(path), path.name)) from None
    out_dir.mkdir(parents=True, exist_ok=True)
    stem = path.stem
    if input_mesh is not None:
        shown = dataclasses.replace(input_mesh, vertices=normalize_vertices(input_mesh.vertices))
        input_view = views.island_view(shown, out_dir / f"{stem}_input.glb")
    else:
        input_view = views.cloud_view(points, out_dir / f"{stem}_input.glb")

    key = compile_key(options.best_of, settings)
    with model.lock:
        compiling = key not in model.compiled
    progress(
        0.0,
        "compiling the sampler for this budget / K / UV setting (once per setting; tens of seconds)"
        if compiling
        else "starting",
    )
    draws = options.best_of
    state = {"stopped": False}

    def on_chunk(steps: int, budget: int, seconds: float) -> bool:
        rate = steps * draws / max(seconds, 1e-9)
        progress(steps / budget, f"generating: {steps} / {budget} tokens, {rate:.0f} tokens/s")
        state["stopped"] = stop is not None and stop.is_set()
        return not state["stopped"]

    try:
        got = generate_cli.sample_meshes(
            cfg,
            model.params,
            points,
            settings,
            best_of=options.best_of,
            seed=options.seed,
            chunk_tokens=CHUNK_TOKENS,
            on_chunk=on_chunk,
        )
    except ValueError as err:
        raise DemoInputError(str(err)) from None
    with model.lock:
        model.compiled.add(key)
    progress(1.0, "writing the files, the pictures and the metrics")
    sample = got.samples[0]
    if state["stopped"] and not sample.ended:  # Stop ended it, not the budget: the message says so
        sample = dataclasses.replace(sample, hit_budget=False)
    obj = out_dir / f"{stem}_sato.obj"
    header = (
        f"sato_jax demo: {path.name} mode={settings.mode} seed={options.seed} "
        f"best_of={options.best_of} tokens={len(sample.tokens)}"
    )
    line = generate_cli.write_sample(obj, sample, header, settings.max_tokens, best_of=options.best_of)
    result = got.result
    rate = (
        f"{result.generated_tokens} tokens in {result.seconds:.2f} s = {got.tokens_per_second:.0f} tokens/s"
    )
    lines = [line.replace(str(obj), obj.name), f"generated {got.draws} sequence(s): {rate}"]
    if state["stopped"]:
        lines.insert(0, "stopped: kept what was made so far")
    mesh = sample.mesh
    if mesh.num_faces == 0:
        lines.insert(0, "the generated mesh is empty (no faces): try another seed, temperature or budget")
        message = "  \n".join(lines)
        return GenerateResult(
            obj, None, input_view, None, None, message, None, 0, len(sample.tokens), state["stopped"]
        )
    glb = write_mesh(out_dir / f"{stem}_sato.glb", mesh, header)
    output_view = views.island_view(mesh, out_dir / f"{stem}_islands.glb")
    uv_picture = render_cli.render_meshes(
        [render_cli.load_for_render(obj)], out_dir / f"{stem}_uv.png", [obj.name], ("iso",), 300, uv=True
    )
    metrics = None
    if input_mesh is not None:
        record, _, _ = evaluate_pair(obj, path, EvalOptions(seed=options.seed))
        metrics = strict_record(record)
    return GenerateResult(
        obj,
        glb,
        input_view,
        output_view,
        uv_picture,
        "  \n".join(lines),  # Markdown line breaks
        metrics,
        mesh.num_faces,
        len(sample.tokens),
        state["stopped"],
    )


def metrics_table(metrics: dict | None) -> str:
    """Markdown of evaluate's geometry record (or why there is none)."""
    if metrics is None:
        return "no metrics: the input is a point cloud (CD / HD / NC / F1 need the input mesh)"
    if metrics.get("error"):
        return f"metrics failed: {metrics['error']}"

    def shown(key):
        value = metrics.get(key)
        return "-" if value is None else f"{value:.4f}"

    head = "| " + " | ".join(k.upper() for k in METRIC_KEYS) + " |"
    rule = "|" + "---|" * len(METRIC_KEYS)
    return f"{head}\n{rule}\n| " + " | ".join(shown(k) for k in METRIC_KEYS) + " |"


TOKENIZE_COLUMNS = (
    ("mode", "mode"),
    ("tokens", "tokens"),
    ("comp_rate", "tokens / (9·faces)"),
    ("faces", "faces"),
    ("strips", "strips"),
    ("islands", "islands"),
    ("dropped", "faces dropped by clean-up"),
    ("roundtrip", "exact round trip"),
)


@dataclasses.dataclass(frozen=True)
class TokenizeResult:
    rows: list  # tokenize_file's rows, tri then quad (UV islands where the mesh has them)
    picture: pathlib.Path  # the quad-mode strips and the mesh's islands, coloured
    message: str


def run_tokenize(model_cfg, path, out_dir: pathlib.Path) -> TokenizeResult:
    """The tokenizer CLI's row for the upload in tri and in quad mode, and a picture of its quad
    strips (one colour per strip, from the decoded tokens) beside its UV islands."""
    path = _check_upload(path)
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise DemoInputError(f"{path.name}: the Tokenize tab needs a mesh ({', '.join(MESH_SUFFIXES)})")
    mesh = load_input_mesh(path, model_cfg)
    if mesh is None:
        raise DemoInputError(f"{path.name}: a point cloud has no faces to tokenize")
    rows = []
    start = time.perf_counter()
    for mode in ("tri", "quad"):
        try:
            row = tokenize_file(path, mode, uv=True)
        except (MeshLoadError, ValueError) as err:
            raise DemoInputError(f"{path.name}: {err}") from None
        row.pop("_first_skip", None)
        row["dropped"] = row["faces_dropped_degenerate"] + row["faces_dropped_duplicate"]
        rows.append(row)
    tokens = encode(mesh.vertices, mesh.faces, mode="quad", face_island=mesh.face_island)
    decoded = decode(tokens, mode="quad")
    strips = dataclasses.replace(decoded.to_mesh(repair=False), face_island=decoded.face_strip)
    islands = dataclasses.replace(mesh, vertices=normalize_vertices(mesh.vertices))
    out_dir.mkdir(parents=True, exist_ok=True)
    picture = render_cli.render_meshes(
        [strips, islands],
        out_dir / f"{path.stem}_strips.png",
        [f"{len(np.unique(decoded.face_strip))} quad-mode strips", "UV islands (grey: none)"],
        ("iso",),
        360,
    )
    message = f"{path.name}: tokenized in tri and quad mode in {time.perf_counter() - start:.2f} s"
    return TokenizeResult(rows, picture, message)


def tokenize_table(rows: list) -> list[list]:
    """Rows of the Tokenize tab's table, in TOKENIZE_COLUMNS order."""

    def cell(row, key):
        value = row[key]
        if key == "comp_rate":
            return "-" if value is None else round(float(value), 3)
        if key == "roundtrip":
            return "yes" if value else "no"
        return value

    return [[cell(row, key) for key, _ in TOKENIZE_COLUMNS] for row in rows]
