"""Preprocess a folder of meshes once: filter, normalize, write ArrayRecord shards + report.json.

    python -m sato_jax.data.preprocess --input DIR --output OUT [--num-shards N] [--shard-index I]
        [--workers W] [--config CFG.yaml] [--set data.filters.min_faces=100 ...] [--force]

The sorted file list is split round-robin: shard s holds files s, s+N, s+2N, … so a cluster
array job can run one ``--shard-index`` per task (e.g. ``--shard-index $SLURM_ARRAY_TASK_ID``).
Each shard writes ``shard-SSSSS-of-NNNNN.array_record`` and, last, its
``shard-SSSSS-of-NNNNN.report.json``; a shard whose report exists is skipped on a re-run
(``--force`` redoes it). After every shard the merged ``report.json`` (counts by reject
reason, face-count histograms, malformed OBJ face records skipped, which shards are done) is
rewritten from the shard reports. Exit status: 0 done, 2 bad arguments/config or an input folder
with no mesh file.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time
from collections.abc import Sequence

import numpy as np

from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.config_files import add_config_arguments, load_sections
from sato_jax.config_schema import ConfigError
from sato_jax.data.config import DataConfig
from sato_jax.data.filters import add_counts, empty_counts, face_count, filter_mesh, load_reject_reason
from sato_jax.data.records import mesh_to_record, shard_name, write_shard
from sato_jax.data.sources import list_mesh_files
from sato_jax.mesh import MESH_SUFFIXES, load_mesh, output_path_problem

# Face-count histogram bin edges (in the filter's unit, data.filters.count_faces_as).
HIST_EDGES: tuple[int, ...] = (0, 100, 250, 500, 1000, 2000, 4000, 8000, 16000, 32000, 64000)


def histogram(values: Sequence[int]) -> dict[str, int]:
    """Counts per bin '[lo, hi)' of HIST_EDGES, plus '>=last'."""
    edges = np.asarray(HIST_EDGES)
    idx = np.searchsorted(edges, np.asarray(values, np.int64), side="right") - 1
    out = {f"[{lo}, {hi})": 0 for lo, hi in zip(HIST_EDGES[:-1], HIST_EDGES[1:])}
    out[f">={HIST_EDGES[-1]}"] = 0
    keys = list(out)
    for i in idx:
        out[keys[int(i)]] += 1
    return out


def process_file(args: tuple[str, str, DataConfig]) -> dict:
    """Load + filter one file (runs in a worker). Returns {record | None, reason, detail, faces}."""
    path, root, cfg = args
    rel = os.path.relpath(path, root) if os.path.isdir(root) else os.path.basename(path)
    try:
        mesh = load_mesh(path)
    except Exception as err:  # MeshLoadError or anything a broken file provokes: counted, not fatal
        return {
            "path": rel,
            "record": None,
            "reason": load_reject_reason(err),
            "detail": str(err),
            "faces": None,
        }
    faces = face_count(mesh.faces, cfg.filters.count_faces_as) if len(mesh.faces) else 0
    skipped = {"skipped_faces": mesh.skipped_faces, "first_skip": mesh.first_skip}  # malformed OBJ faces
    result = filter_mesh(mesh, cfg.filters, uv=cfg.uv)
    if not result.accepted:
        return {
            "path": rel,
            "record": None,
            "reason": result.reason,
            "detail": result.detail,
            "faces": faces,
            **skipped,
        }
    return {
        "path": rel,
        "record": mesh_to_record(result.mesh, rel),
        "reason": None,
        "detail": "",
        "faces": faces,
        **skipped,
    }


def _shard_report_path(output: str, index: int, count: int) -> str:
    return os.path.join(output, shard_name(index, count).replace(".array_record", ".report.json"))


def _write_json(path: str, obj) -> None:
    tmp = f"{path}.tmp-{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2)
    os.replace(tmp, path)


def run_shard(
    files: Sequence[str],
    root: str,
    output: str,
    index: int,
    count: int,
    cfg: DataConfig,
    pool,
    progress: bool,
) -> dict:
    """Process one shard's files (in order) and write its ArrayRecord file and shard report."""
    from tqdm import tqdm

    start = time.perf_counter()
    counts, faces_all, faces_kept, rejects = empty_counts(), [], [], []
    skipped_faces = []  # files the reader skipped malformed face records of

    def records():
        jobs = [(f, root, cfg) for f in files]
        results = pool.imap(process_file, jobs, chunksize=4) if pool else map(process_file, jobs)
        bar = tqdm(
            results,
            total=len(jobs),
            desc=f"shard {index}/{count}",
            unit="mesh",
            disable=not progress or not sys.stderr.isatty(),  # no bar frames in a redirected log
        )
        for res in bar:
            if res["faces"] is not None:
                faces_all.append(res["faces"])
            if res.get("skipped_faces"):
                skipped_faces.append(
                    {"path": res["path"], "faces": res["skipped_faces"], "first": res["first_skip"]}
                )
            if res["reason"] is None:
                counts["accepted"] += 1
                faces_kept.append(res["faces"])
                yield res["record"]
            else:
                counts[res["reason"]] += 1
                rejects.append({"path": res["path"], "reason": res["reason"], "detail": res["detail"]})

    written = write_shard(os.path.join(output, shard_name(index, count)), records())
    report = {
        "shard_index": index,
        "num_shards": count,
        "files": len(files),
        "records": written,
        "counts": counts,
        "face_histogram_accepted": histogram(faces_kept),
        "face_histogram_readable": histogram(faces_all),
        "seconds": round(time.perf_counter() - start, 3),
        "rejects": rejects,
        "faces_skipped": sum(s["faces"] for s in skipped_faces),
        "skipped_faces_files": skipped_faces,
    }
    _write_json(_shard_report_path(output, index, count), report)
    return report


def merge_reports(output: str, count: int, total_files: int, cfg: DataConfig) -> dict:
    """Combine the shard reports present in ``output`` into ``report.json``."""
    done, counts = [], empty_counts()
    hist_kept, hist_all = histogram([]), histogram([])
    records = faces_skipped = 0
    for s in range(count):
        path = _shard_report_path(output, s, count)
        if not os.path.exists(path):
            continue
        with open(path) as f:
            rep = json.load(f)
        done.append(s)
        counts = add_counts(counts, rep["counts"])
        hist_kept = add_counts(hist_kept, rep["face_histogram_accepted"])
        hist_all = add_counts(hist_all, rep["face_histogram_readable"])
        records += rep["records"]
        faces_skipped += rep.get("faces_skipped", 0)
    report = {
        "num_shards": count,
        "shards_done": done,
        "shards_missing": [s for s in range(count) if s not in done],
        "files": total_files,
        "records": records,
        "counts": counts,
        "faces_skipped": faces_skipped,
        "face_unit": cfg.filters.count_faces_as,
        "face_histogram_accepted": hist_kept,
        "face_histogram_readable": hist_all,
        "filters": {**cfg.filters.__dict__, "uv": cfg.uv},
    }
    _write_json(os.path.join(output, "report.json"), report)
    return report


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m sato_jax.data.preprocess",
        description="Filter and normalize a folder of meshes into ArrayRecord shards plus report.json.",
    )
    p.add_argument(
        "--input", required=True, help=f"folder of {'/'.join(MESH_SUFFIXES)} files (searched recursively)"
    )
    p.add_argument("--output", required=True, help="output folder for shard-*.array_record and report.json")
    p.add_argument(
        "--num-shards", type=int, default=1, help="split the sorted file list round-robin into N shards"
    )
    p.add_argument(
        "--shard-index",
        type=int,
        default=None,
        help="process only this shard (0-based; e.g. $SLURM_ARRAY_TASK_ID); default: all shards",
    )
    p.add_argument("--workers", type=int, default=1, help="worker processes loading and filtering meshes")
    add_config_arguments(
        p,
        config_help="YAML config whose data.filters / data.uv set the thresholds (default: the schema's)",
        example="data.filters.min_faces=100",
        required=False,
    )
    p.add_argument("--force", action="store_true", help="redo shards that already have a report")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    return p


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        cfg = load_sections(args.config, args.overrides, {"data": DataConfig})["data"]
    except ConfigError as err:
        return _fail(str(err))
    if args.num_shards < 1:
        parser.error("--num-shards must be >= 1")
    if args.shard_index is not None and not 0 <= args.shard_index < args.num_shards:
        parser.error(f"--shard-index must be in [0, {args.num_shards}), got {args.shard_index}")
    if args.workers < 1:
        parser.error("--workers must be >= 1")
    try:
        files = list_mesh_files(args.input)
    except FileNotFoundError as err:
        return _fail(f"--input {err}")
    if not files:
        return _fail(f"--input {args.input!r}: no mesh files ({', '.join(MESH_SUFFIXES)}) in it")
    problem = output_path_problem(args.output, directory=True)
    if problem:
        return _fail(f"--output {args.output}: {problem}")
    os.makedirs(args.output, exist_ok=True)
    shards = [args.shard_index] if args.shard_index is not None else list(range(args.num_shards))
    todo = [
        s
        for s in shards
        if args.force or not os.path.exists(_shard_report_path(args.output, s, args.num_shards))
    ]
    for s in sorted(set(shards) - set(todo)):
        print(f"shard {s}: already done, skipped (use --force to redo)", file=sys.stderr)
    pool = multiprocessing.get_context("spawn").Pool(args.workers) if args.workers > 1 and todo else None
    try:
        for s in todo:
            rep = run_shard(
                files[s :: args.num_shards],
                args.input,
                args.output,
                s,
                args.num_shards,
                cfg,
                pool,
                not args.no_progress,
            )
            rejected = {k: v for k, v in rep["counts"].items() if v and k != "accepted"}
            skipped = rep["faces_skipped"]
            print(
                f"shard {s}: {rep['records']}/{rep['files']} kept, rejected {rejected}"
                + (f", {skipped} malformed face records skipped" if skipped else ""),
                file=sys.stderr,
            )
    finally:
        if pool is not None:
            pool.close()
            pool.join()
    report = merge_reports(args.output, args.num_shards, len(files), cfg)
    keys = ("files", "records", "shards_done", "shards_missing", "counts", "faces_skipped")
    print(json.dumps({k: report[k] for k in keys}, allow_nan=False))
    if report["records"] == 0 and not report["shards_missing"]:
        # Every shard ran and none kept a mesh: training on this output would fail at its first
        # batch. (One shard of several keeping none is legitimate; the merged count decides.)
        rejected = {k: v for k, v in report["counts"].items() if v and k != "accepted"}
        print(
            f"error: no mesh of the {report['files']} under {args.input} was kept (rejected {rejected}); "
            f"{os.path.join(args.output, 'report.json')} lists each file's reason",
            file=sys.stderr,
        )
        return 1
    return 0


def _fail(message: str) -> int:
    print(f"error: {message}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
