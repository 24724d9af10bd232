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

from sato_jax.mesh import MESH_SUFFIXES, MeshLoadError, load_mesh
from sato_jax.tokenizer.encode import encode_with_report
from sato_jax.tokenizer.stats import mesh_stats, roundtrip_exact

ROW_KEYS = (
    "path",
    "mode",
    "uv",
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
)
_MEAN_KEYS = ROW_KEYS[3:]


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
    """Load, encode and check one mesh → a row with `ROW_KEYS`. Raises MeshLoadError/ValueError."""
    mesh = load_mesh(path)
    islands = mesh.face_island if uv else None
    start = time.perf_counter()
    tokens, report = encode_with_report(mesh.vertices, mesh.faces, mode=mode, face_island=islands)
    encode_ms = (time.perf_counter() - start) * 1e3
    stats = mesh_stats(tokens, report.cleanup.faces_encoded)
    exact = roundtrip_exact(mesh.vertices, mesh.faces, mode=mode, face_island=islands)
    return {
        "path": str(path),
        "mode": mode,
        "uv": islands is not None,
        "faces": report.cleanup.faces_encoded,
        "vertices": report.cleanup.vertices_in - report.cleanup.vertices_merged,
        "tokens": stats["tokens"],
        "comp_rate": stats["comp_rate"],
        "strips": stats["strips"],
        "islands": stats["islands"],
        "frac_c1": stats["frac_c1"],
        "frac_c2": stats["frac_c2"],
        "frac_c3": stats["frac_c3"],
        "encode_ms": encode_ms,
        "roundtrip": bool(exact),
    }


def summarize(rows: list[dict], failed: int, mode: str, uv: bool) -> dict:
    """Means of the numeric row keys (roundtrip: the fraction that is exact)."""
    summary = {"summary": True, "mode": mode, "uv": uv, "meshes": len(rows), "failed": failed}
    for k in _MEAN_KEYS:
        values = [float(r[k]) for r in rows if not (isinstance(r[k], float) and np.isnan(r[k]))]
        summary[k] = float(np.mean(values)) if values else float("nan")
    return summary


def _table_line(row: dict) -> str:
    name = pathlib.Path(row["path"]).name if "path" in row else f"MEAN of {row['meshes']}"
    return (
        f"{name[:32]:<32} {row['faces']:>8.0f} {row['vertices']:>8.0f} {row['tokens']:>9.0f} "
        f"{row['comp_rate']:>6.3f} {row['strips']:>7.0f} {row['islands']:>6.0f} "
        f"{row['frac_c1']:>5.1%} {row['frac_c2']:>5.1%} {row['frac_c3']:>5.1%} {row['encode_ms']:>8.1f} "
        f"{'yes' if row['roundtrip'] is True else 'no' if row['roundtrip'] is False else format(row['roundtrip'], '.0%'):>5}"
    )


_HEADER = (
    f"{'mesh':<32} {'faces':>8} {'verts':>8} {'tokens':>9} {'comp':>6} {'strips':>7} {'isl':>6} "
    f"{'c1':>5} {'c2':>5} {'c3':>5} {'enc_ms':>8} {'exact':>5}"
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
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


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    files = find_mesh_files(args.paths)
    rows, failed = [], 0
    if not args.json:
        print(_HEADER)
    for path in tqdm(files, desc="tokenize", unit="mesh", disable=len(files) < 2, file=sys.stderr):
        try:
            row = tokenize_file(path, args.mode, args.uv)
        except (MeshLoadError, ValueError) as err:
            failed += 1
            reason = str(err) if isinstance(err, MeshLoadError) else f"{path}: {err}"
            tqdm.write(f"skipped {reason}", file=sys.stderr)
            continue
        rows.append(row)
        if args.json:
            tqdm.write(json.dumps(row), file=sys.stdout)
        else:
            tqdm.write(_table_line(row), file=sys.stdout)
    summary = summarize(rows, failed, args.mode, args.uv)
    if args.json:
        print(json.dumps(summary))
    elif rows:
        print(_table_line(summary))
    print(f"{len(rows)} tokenized, {failed} failed", file=sys.stderr)
    return 0 if rows else 1
