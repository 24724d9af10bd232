"""End-to-end overfit proof (issue #7, paper Sec. 5.5.1): train → sample → decode → evaluate.

    python -m benchmarks.overfit [--config configs/overfit.yaml] [--workdir runs/overfit] [--skip-train]

Trains ``configs/overfit.yaml`` (4 procedural quad meshes × 4 z-rotations) with
``python -m sato_jax.train`` (or reuses a trained ``--workdir``), then for every (mesh, rotation):
writes the rotated, normalized ground truth as OBJ, samples its condition point cloud from that
file exactly like ``python -m sato_jax.generate`` does, generates all 16 sequences in one batch with
the cached sampler, decodes each sequence in ``tri`` and ``quad`` mode, writes the meshes and scores
them. One JSON object per line on stdout: ``pair`` rows per (mesh, rotation, mode), then ``summary``.

Exact-face match: the ground truth's quantized faces are the tokenizer's own view of it,
``decode(encode(gt, mode=data.mode), mode=M)`` (quad mode: exactly the quantized polygons, by the
round-trip property; tri mode: each quad split along its strip diagonal, SPEC §2.3). Faces compare
as cyclic sequences of quantized vertex cells, either orientation. ``exact_face_match`` is the
fraction of ground-truth faces present in the output (recall), ``face_precision`` the fraction of
output faces present in the ground truth. CD / F1 / NC / HD come from ``sato_jax.eval`` (SPEC §7)
with ``--eval-points`` samples per mesh.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import sys

import numpy as np

from benchmarks.jsonl import emit
from benchmarks.trainer_run import add_hugepage_flag, run_trainer
from sato_jax.cli_help import DefaultsHelpFormatter

MODES = ("tri", "quad")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m benchmarks.overfit",
        description="Overfit a small model on 4 meshes x 4 z-rotations, sample them back, measure.",
        formatter_class=DefaultsHelpFormatter,
    )
    p.add_argument("--config", default="configs/overfit.yaml", help="training config")
    p.add_argument("--workdir", default="runs/overfit", help="training workdir (checkpoints, metrics)")
    p.add_argument("--skip-train", action="store_true", help="reuse the trained --workdir, do not train")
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
        help="folder for the ground-truth and generated OBJ files (default: WORKDIR/overfit_eval)",
    )
    p.add_argument("--temperature", type=float, default=0.5, help="sampling temperature (paper: 0.5)")
    p.add_argument("--seed", type=int, default=0, help="seed of the condition points and of the sampler")
    p.add_argument(
        "--meshes", type=int, default=None, help="evaluate only the first N training meshes (default: all)"
    )
    p.add_argument(
        "--eval-points",
        type=int,
        default=1_000_000,
        help="surface samples per mesh for CD/F1 (the paper's 100K has an F1 floor of ~0.8 at "
        "threshold 0.003 even for identical meshes; see the README, Evaluation)",
    )
    p.add_argument(
        "--rotations",
        default="0,1,2,3",
        help="comma-separated quarter turns about z to evaluate (0..3; default all four)",
    )
    p.add_argument("--chunk-tokens", type=int, default=256, help="sampler tokens per jitted chunk")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    add_hugepage_flag(p, "the trainer")
    return p


# ----------------------------------------------------------------------------- pure helpers
def face_keys(cells: np.ndarray, faces: np.ndarray) -> set[tuple]:
    """Set of face keys, equal for the same cyclic cell sequence in either orientation (the
    tokenizer's ``canonical_faces``). cells (N, 3) int quantized vertex cells; faces (F, 4) int, -1 pad."""
    from sato_jax.tokenizer import canonical_faces
    from sato_jax.tokenizer.quantize import cell_keys

    return {tuple(row) for row in canonical_faces(faces, cell_keys(np.asarray(cells))).tolist()}


def face_match(pred_keys: set, gt_keys: set) -> tuple[float, float]:
    """(recall = |pred ∩ gt| / |gt|, precision = |pred ∩ gt| / |pred|); 0 for an empty side."""
    common = len(pred_keys & gt_keys)
    recall = common / len(gt_keys) if gt_keys else 0.0
    precision = common / len(pred_keys) if pred_keys else 0.0
    return recall, precision


def quad_fraction(faces: np.ndarray) -> float:
    """Fraction of (F, 4) -1-padded faces that are quads (0 for no faces)."""
    faces = np.asarray(faces)
    return float((faces[:, 3] >= 0).mean()) if len(faces) else 0.0


# ----------------------------------------------------------------------------- stages
def train(args) -> float:
    return run_trainer(
        args.config,
        args.workdir,
        args.overrides,
        no_progress=args.no_progress,
        hugepages=args.malloc_hugepages == "on",
    )[0]


def training_meshes(cfg, limit: int | None):
    """[(name, filtered Mesh)] of the config's training source, as the data pipeline sees them."""
    from sato_jax.data.filters import filter_mesh
    from sato_jax.data.sources import make_source

    source = make_source(cfg.data)
    out = []
    for i in range(len(source) if limit is None else min(limit, len(source))):
        result = filter_mesh(source.load(i), cfg.data.filters, uv=cfg.data.uv)
        if not result.accepted:
            raise SystemExit(
                f"error: training mesh {source.name(i)} is rejected by the filters: {result.reason}"
            )
        out.append((source.name(i), result.mesh))
    return out


def _mean_or_none(values) -> float | None:
    """Mean of the finite values (6 decimals), None when there is none: strict JSON has no NaN."""
    finite = [v for v in values if v is not None and np.isfinite(v)]
    return round(float(np.mean(finite)), 6) if finite else None


def last_train_record(workdir: str) -> tuple[int | None, float | None]:
    """(step, loss) of the last logged training step in WORKDIR/metrics.jsonl, (None, None) without one."""
    from sato_jax.eval.pictures import read_metrics_jsonl

    losses = read_metrics_jsonl(os.path.join(workdir, "metrics.jsonl"))[0].get("loss")
    return (None, None) if losses is None else (int(losses[-1, 0]), float(losses[-1, 1]))


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        rotations = sorted({int(r) for r in args.rotations.split(",") if r.strip()})
    except ValueError:
        parser.error(f"--rotations: expected comma-separated integers in 0..3, got {args.rotations!r}")
    if not rotations or not all(0 <= r <= 3 for r in rotations):
        parser.error(f"--rotations: expected integers in 0..3, got {args.rotations!r}")
    if args.eval_points < 1 or (args.meshes is not None and args.meshes < 1):
        parser.error("--eval-points and --meshes must be >= 1")
    train_seconds = None
    if not args.skip_train:
        train_seconds = train(args)

    from sato_jax.data.pipeline import rotate_z
    from sato_jax.eval.metrics import mesh_metrics
    from sato_jax.mesh import Mesh, normalize_vertices, write_mesh
    from sato_jax.sampling.checkpoint import InferenceCheckpointError, load_params_for_inference
    from sato_jax.sampling.condition import load_condition_points
    from sato_jax.sampling.sampler import Sampler
    from sato_jax.tokenizer import decode, encode

    try:
        cfg, params = load_params_for_inference(args.workdir)
    except InferenceCheckpointError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    out_dir = pathlib.Path(args.out or os.path.join(args.workdir, "overfit_eval"))
    out_dir.mkdir(parents=True, exist_ok=True)
    train_mode = cfg.data.mode

    # Ground truth per (mesh, rotation): rotated + normalized like the pipeline, written as OBJ; the
    # condition is sampled from that file the way `python -m sato_jax.generate --input GT` does.
    pairs, clouds = [], []
    for mesh_index, (name, mesh) in enumerate(training_meshes(cfg, args.meshes)):
        family = name.split(":")[1] if name.startswith("procedural:") else pathlib.Path(name).stem
        for k in rotations:
            vertices = normalize_vertices(rotate_z(mesh.vertices, k))
            gt = Mesh(vertices, mesh.faces, mesh.face_island)
            stem = f"{mesh_index}_{family}_rot{k * 90}"
            gt_path = write_mesh(out_dir / f"{stem}_gt.obj", gt, f"ground truth {name} rotated {k * 90} deg")
            gt_tokens = np.asarray(encode(vertices, mesh.faces, mode=train_mode), np.int32)
            pairs.append(
                dict(
                    mesh=mesh_index,
                    family=family,
                    rotation=k * 90,
                    stem=stem,
                    gt=gt,
                    gt_path=gt_path,
                    gt_tokens=gt_tokens,
                )
            )
            clouds.append(load_condition_points(gt_path, cfg.data.num_points, seed=args.seed))
    points = np.stack(clouds).astype(np.float32)

    # All sequences in one batch: one compilation, and the batch throughput is what a user gets.
    result = Sampler(cfg.model).generate(
        params,
        points,
        temperature=args.temperature,
        max_tokens=cfg.model.window,
        seed=args.seed,
        uv=cfg.data.uv,
        chunk_tokens=args.chunk_tokens,
        progress=not args.no_progress,
    )
    batch_rate = result.generated_tokens / max(result.seconds, 1e-9)

    rows = []
    for i, pair in enumerate(pairs):
        tokens = result.tokens[i, : result.lengths[i]]
        gt_tokens = pair["gt_tokens"]
        exact_sequence = len(tokens) == len(gt_tokens) and bool((tokens == gt_tokens).all())
        for mode in MODES:
            ref = decode(gt_tokens, mode=mode)
            decoded = decode(tokens, mode=mode)
            pred = decoded.to_mesh(repair=True)
            pred_path = write_mesh(
                out_dir / f"{pair['stem']}_{mode}.obj", pred, f"generated {pair['stem']} {mode}"
            )
            recall, precision = face_match(
                face_keys(decoded.cells, decoded.faces), face_keys(ref.cells, ref.faces)
            )
            row = {
                "name": "pair",
                "mesh": pair["mesh"],
                "family": pair["family"],
                "rotation": pair["rotation"],
                "mode": mode,
                "gt_faces": len(ref.faces),
                "pred_faces": int(pred.num_faces),
                "exact_face_match": round(recall, 4),
                "face_precision": round(precision, 4),
                "exact_sequence": exact_sequence,
                "gt_tokens": len(gt_tokens),
                "pred_tokens": len(tokens),
                "ended": bool(result.ended[i]),
            }
            if mode == "quad":
                row["quad_fraction"] = round(quad_fraction(pred.faces), 4)
                row["gt_quad_fraction"] = round(quad_fraction(pair["gt"].faces), 4)
            try:
                geo = mesh_metrics(pred, pair["gt"], num_points=args.eval_points, seed=args.seed)
                row.update(cd=round(geo.cd, 6), f1=round(geo.f1, 4), nc=round(geo.nc, 4), hd=round(geo.hd, 5))
            except ValueError as err:  # an empty / degenerate prediction scores as a failure
                row.update(cd=None, f1=0.0, nc=None, hd=None, error=str(err))
            row["tokens_per_s_batch"] = round(batch_rate, 1)
            row["pred_path"], row["gt_path"] = str(pred_path), str(pair["gt_path"])
            emit(row)
            rows.append(row)

    tri = [r for r in rows if r["mode"] == "tri"]
    quad = [r for r in rows if r["mode"] == "quad"]
    final_step, final_loss = last_train_record(args.workdir)
    summary = {
        "name": "summary",
        "pairs": len(tri),
        "temperature": args.temperature,
        "train_mode": train_mode,
        "tri_min_exact_face_match": min(r["exact_face_match"] for r in tri),
        "tri_mean_exact_face_match": round(float(np.mean([r["exact_face_match"] for r in tri])), 4),
        "tri_min_f1": min(r["f1"] for r in tri),
        "tri_mean_cd": _mean_or_none([r["cd"] for r in tri]),  # over the pairs that have a CD
        "quad_min_exact_face_match": min(r["exact_face_match"] for r in quad),
        "quad_min_quad_fraction": min(r["quad_fraction"] for r in quad),
        "exact_sequences": sum(r["exact_sequence"] for r in tri),
        "target_met": bool(
            all(r["exact_face_match"] >= 0.95 and r["f1"] >= 0.95 for r in tri)
            and all(r["quad_fraction"] >= 0.9 for r in quad)
        ),
        "eval_points": args.eval_points,
        "generated_tokens": result.generated_tokens,
        "generation_seconds": round(result.seconds, 2),
        "generation_compile_seconds": round(result.compile_seconds, 1),
        "tokens_per_s_batch": round(batch_rate, 1),
        "tokens_per_s_per_sequence": round(batch_rate / len(pairs), 1),
        "batch": len(pairs),
        "train_seconds": None if train_seconds is None else round(train_seconds, 1),
        "final_step": final_step,
        "final_loss": final_loss,
        "cpu_count": os.cpu_count(),
        "load_avg_1m": round(os.getloadavg()[0], 2),
    }
    emit(summary)
    return 0


if __name__ == "__main__":
    sys.exit(main())
