"""Headless pictures of meshes and of training runs.

    python -m sato_jax.render MESH [MESH ...] --out PNG     meshes side by side, several views
    python -m sato_jax.render --metrics WORKDIR [--out PNG]  loss curve of WORKDIR/metrics.jsonl

Meshes are drawn with their wireframe, quads as quads, faces coloured by UV island (grey when the
file has none) and shaded two-sided. One column per mesh (e.g. pred then gt), one row per view.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from tqdm import tqdm

from sato_jax.eval.pictures import DEFAULT_VIEWS, VIEWS, loss_curve, mesh_grid, save_png
from sato_jax.mesh import MeshLoadError, load_mesh


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m sato_jax.render",
        description=__doc__.split("\n\n")[0],
        formatter_class=argparse.ArgumentDefaultsHelpFormatter,
    )
    parser.add_argument("meshes", nargs="*", type=pathlib.Path, help="mesh files, drawn left to right")
    parser.add_argument(
        "--out", type=pathlib.Path, help="PNG to write (default with --metrics: WORKDIR/loss.png)"
    )
    parser.add_argument(
        "--views",
        default=",".join(DEFAULT_VIEWS),
        help=f"comma-separated views, one row each, from: {', '.join(VIEWS)}",
    )
    parser.add_argument("--panel", type=int, default=400, help="size of one square panel in pixels")
    parser.add_argument("--titles", nargs="*", help="one title per mesh (default: the file names)")
    parser.add_argument(
        "--metrics", type=pathlib.Path, metavar="WORKDIR", help="plot WORKDIR/metrics.jsonl instead"
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.metrics is not None:
        if args.meshes:
            parser.error("give either mesh files or --metrics WORKDIR, not both")
        out = args.out or args.metrics / "loss.png"
        try:
            fig = loss_curve(args.metrics)
        except (FileNotFoundError, ValueError) as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
        print(save_png(fig, out))
        return 0
    if not args.meshes:
        parser.error("give at least one mesh file (or --metrics WORKDIR)")
    if args.out is None:
        parser.error("--out PNG is required when rendering meshes")
    views = [v.strip() for v in args.views.split(",") if v.strip()]
    unknown = [v for v in views if v not in VIEWS]
    if unknown or not views:
        parser.error(f"--views: unknown view(s) {unknown}; choose from {', '.join(VIEWS)}")
    if args.panel < 32:
        parser.error(f"--panel must be >= 32 pixels, got {args.panel}")
    titles = args.titles or [p.name for p in args.meshes]
    if len(titles) != len(args.meshes):
        parser.error(f"--titles has {len(titles)} entries for {len(args.meshes)} meshes")
    meshes = []
    for path in tqdm(args.meshes, desc="load", unit="mesh", disable=not sys.stderr.isatty(), file=sys.stderr):
        try:
            meshes.append(load_mesh(path))
        except MeshLoadError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
    print(save_png(mesh_grid(meshes, titles, views, args.panel), args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
