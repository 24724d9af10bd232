"""`python -m sato_jax.tokenizer PATH... [--mode tri|quad] [--uv] [--json]`: tokenize mesh files and
report per-mesh statistics and whether the round trip is exact."""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
import time

import numpy as np
from tqdm import tqdm

from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.mesh import MESH_SUFFIXES, MeshLoadError, load_mesh, skipped_faces_note
from sato_jax.tokenizer.encode import encode_with_report
from sato_jax.tokenizer.stats import mesh_stats, roundtrip_exact

ROW_KEYS = (
    "path",
    "mode",
    "uv",
    "uv_source",
    "faces",
    "vertices",
    "tokens",
    "comp_rate",
    "strips",
    "islands",
    "frac_c1",
    "frac_c2",
    "frac_c3",
    "encode_ms",
    "roundtrip",
    "faces_skipped",
    "faces_dropped_degenerate",
    "faces_dropped_duplicate",
    "null_reason",
)
_MEAN_KEYS = tuple(k for k in ROW_KEYS if k not in ("path", "mode", "uv", "uv_source", "null_reason"))


def json_line(obj: dict) -> str:
    """One strict JSON line: non-finite floats are never written (json raises if one is left)."""
    return json.dumps(obj, allow_nan=False)


def find_mesh_files(paths: list[str]) -> list[pathlib.Path]:
    """Files as given, directories recursed (sorted) for mesh suffixes; missing paths are kept so
    that they are reported as failures."""
    found: list[pathlib.Path] = []
    for p in map(pathlib.Path, paths):
        if p.is_dir():
            found += sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in MESH_SUFFIXES)
        else:
            found.append(p)
    return found


def tokenize_file(path: pathlib.Path, mode: str, uv: bool) -> dict:
    """Load, encode and check one mesh → a row with `ROW_KEYS`. Raises MeshLoadError/ValueError.

    uv_source: where the islands came from, as `load_mesh` says (`Mesh.island_source`): "uv"
    (texture coordinates: OBJ vt indices, GLB / PLY UVs), "ids" (explicit island ids), "none" (--uv
    asked, the mesh has neither: encoded without islands) or None without --uv. faces_skipped:
    malformed face records the reader skipped; faces_dropped_*: faces clean-up removed. A value that does not exist (the
    compression rate when no face is left) is None, with the why in null_reason.
    """
    mesh = load_mesh(path)
    islands = mesh.face_island if uv else None
    start = time.perf_counter()
    tokens, report = encode_with_report(mesh.vertices, mesh.faces, mode=mode, face_island=islands)
    encode_ms = (time.perf_counter() - start) * 1e3
    stats = mesh_stats(tokens, report.cleanup.faces_encoded)
    exact = roundtrip_exact(mesh.vertices, mesh.faces, mode=mode, face_island=islands)
    no_face = report.cleanup.faces_encoded == 0
    return {
        "path": str(path),
        "mode": mode,
        "uv": islands is not None,
        "uv_source": ((mesh.island_source or "uv") if islands is not None else "none") if uv else None,
        "faces": report.cleanup.faces_encoded,
        "vertices": report.cleanup.vertices_in - report.cleanup.vertices_merged,
        "tokens": stats["tokens"],
        "comp_rate": None if no_face else stats["comp_rate"],
        "strips": stats["strips"],
        "islands": stats["islands"],
        "frac_c1": stats["frac_c1"],
        "frac_c2": stats["frac_c2"],
        "frac_c3": stats["frac_c3"],
        "encode_ms": encode_ms,
        "roundtrip": bool(exact),
        "faces_skipped": mesh.skipped_faces,
        "faces_dropped_degenerate": report.cleanup.faces_dropped_degenerate,
        "faces_dropped_duplicate": report.cleanup.faces_dropped_duplicate,
        "null_reason": "comp_rate: no face left after clean-up" if no_face else None,
        "_first_skip": mesh.first_skip,  # for the CLI's warning line; not printed in rows
    }


def summarize(rows: list[dict], failed: int, mode: str, uv: bool) -> dict:
    """Means of the numeric row keys (roundtrip: the fraction that is exact); a mean over no
    value is None, said in null_reason."""
    summary = {"summary": True, "mode": mode, "uv": uv, "meshes": len(rows), "failed": failed}
    empty = []
    for k in _MEAN_KEYS:
        values = [float(r[k]) for r in rows if r[k] is not None and np.isfinite(float(r[k]))]
        summary[k] = float(np.mean(values)) if values else None
        if not values:
            empty.append(k)
    summary["null_reason"] = (
        ("no mesh was tokenized" if not rows else f"{', '.join(empty)}: no mesh has a value")
        if empty
        else None
    )
    return summary


def _fmt(value, spec: str, width: int) -> str:
    return f"{'-':>{width}}" if value is None else format(value, f">{width}{spec}")


def _table_line(row: dict) -> str:
    name = pathlib.Path(row["path"]).name if "path" in row else f"MEAN of {row['meshes']}"
    exact = row["roundtrip"]
    exact = (
        "-" if exact is None else "yes" if exact is True else "no" if exact is False else format(exact, ".0%")
    )
    dropped = (
        None
        if row["faces_dropped_degenerate"] is None
        else row["faces_dropped_degenerate"] + row["faces_dropped_duplicate"]
    )
    return (
        f"{name[:32]:<32} {_fmt(row['faces'], '.0f', 8)} {_fmt(row['vertices'], '.0f', 8)} "
        f"{_fmt(row['tokens'], '.0f', 9)} {_fmt(row['comp_rate'], '.3f', 6)} {_fmt(row['strips'], '.0f', 7)} "
        f"{_fmt(row['islands'], '.0f', 6)} {_fmt(row['frac_c1'], '.1%', 5)} {_fmt(row['frac_c2'], '.1%', 5)} "
        f"{_fmt(row['frac_c3'], '.1%', 5)} {_fmt(row['encode_ms'], '.1f', 8)} {exact:>5} "
        f"{_fmt(row['faces_skipped'], '.0f', 5)} {_fmt(dropped, '.0f', 5)}"
    )


_HEADER = (
    f"{'mesh':<32} {'faces':>8} {'verts':>8} {'tokens':>9} {'comp':>6} {'strips':>7} {'isl':>6} "
    f"{'c1':>5} {'c2':>5} {'c3':>5} {'enc_ms':>8} {'exact':>5} {'skip':>5} {'drop':>5}"
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m sato_jax.tokenizer",
        description="Tokenize meshes with the SATO strip tokenizer and report statistics per mesh "
        "(faces and vertices after clean-up, tokens incl. BOS/EOS, compression rate = tokens / "
        "(faces x 9), strips, islands, level fractions, encode time, exact round trip).",
    )
    p.add_argument(
        "paths", nargs="+", metavar="PATH", help="mesh files or directories (searched recursively)"
    )
    p.add_argument(
        "--mode", choices=("tri", "quad"), default="tri", help="strip mode: tri (stride 1) or quad (stride 2)"
    )
    p.add_argument(
        "--uv",
        action="store_true",
        help="UV mode: use the mesh's UV islands (OBJ vt seams) where it has them",
    )
    p.add_argument("--json", action="store_true", help="one JSON object per mesh, then a summary object")
    return p


def _warnings(row: dict) -> list[str]:
    """What the row says that a reader of the table might miss, one line each."""
    lines = []
    skipped = skipped_faces_note(row["path"], row["faces_skipped"], row["_first_skip"])
    if skipped:
        lines.append(f"warning: {skipped}")
    if row["uv_source"] == "none":
        lines.append(
            f"warning: {row['path']}: --uv, but the mesh has no UVs (no vt indices): tokenized without islands"
        )
    dropped = row["faces_dropped_degenerate"] + row["faces_dropped_duplicate"]
    if dropped:
        lines.append(
            f"warning: {row['path']}: clean-up dropped {dropped} face(s) ({row['faces_dropped_degenerate']} "
            f"degenerate, {row['faces_dropped_duplicate']} duplicate)"
        )
    if row["faces"] == 0:
        lines.append(f"warning: {row['path']}: no face is left to tokenize: the sequence holds no strip")
    return lines


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    files = find_mesh_files(args.paths)
    meshless = [p for p in args.paths if pathlib.Path(p).is_dir() and not find_mesh_files([p])]
    for folder in meshless:  # said, not silently nothing: a folder without any mesh file in it
        print(
            f"warning: {folder}: no mesh files ({', '.join(MESH_SUFFIXES)}) in this directory",
            file=sys.stderr,
        )
    rows, failed = [], 0
    if not args.json:
        print(_HEADER)
    # Bar frames only on a terminal: a redirected log gets rows and warnings, no "\r" frames.
    bar = tqdm(
        files,
        desc="tokenize",
        unit="mesh",
        disable=len(files) < 2 or not sys.stderr.isatty(),
        file=sys.stderr,
    )
    for path in bar:
        try:
            row = tokenize_file(path, args.mode, args.uv)
        except (MeshLoadError, ValueError) as err:
            failed += 1
            reason = str(err) if isinstance(err, MeshLoadError) else f"{path}: {err}"
            tqdm.write(f"skipped {reason}", file=sys.stderr)
            continue
        for line in _warnings(row):
            tqdm.write(line, file=sys.stderr)
        row.pop("_first_skip")
        rows.append(row)
        if args.json:
            tqdm.write(json_line(row), file=sys.stdout)
        else:
            tqdm.write(_table_line(row), file=sys.stdout)
    summary = summarize(rows, failed, args.mode, args.uv)
    if args.json:
        print(json_line(summary))
    elif rows:
        print(_table_line(summary))
    print(f"{len(rows)} tokenized, {failed} failed", file=sys.stderr)
    return 0 if rows else 1
