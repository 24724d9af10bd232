"""Headless pictures of meshes and of training runs.

    python -m sato_jax.render MESH [MESH ...] --out PNG     meshes side by side, several views
    python -m sato_jax.render --metrics WORKDIR [--out PNG]  loss curve of WORKDIR/metrics.jsonl

Meshes are drawn with their wireframe, quads as quads, faces coloured by UV island (written island
ids or UV connectivity; grey when the file has neither) and shaded two-sided. One column per mesh
(e.g. pred then gt), one row per view; `--uv` gives one row per mesh with a checkerboard-textured
view and the 2-D UV layout beside its 3-D views.
"""

from __future__ import annotations

import argparse
import pathlib
import sys

from tqdm import tqdm

from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.eval.pictures import DEFAULT_VIEWS, PANELS, loss_curve, mesh_grid, save_png
from sato_jax.mesh import MeshLoadError, load_mesh, output_path_problem


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m sato_jax.render",
        description=__doc__.split("\n\n")[0],
        formatter_class=DefaultsHelpFormatter,
    )
    parser.add_argument("meshes", nargs="*", type=pathlib.Path, help="mesh files, drawn left to right")
    parser.add_argument(
        "--out", type=pathlib.Path, help="PNG to write (default with --metrics: WORKDIR/loss.png)"
    )
    parser.add_argument(
        "--views",
        default=",".join(DEFAULT_VIEWS),
        help=f"comma-separated views, one row each, from: {', '.join(PANELS)} (checker: textured "
        "through the UVs; uv: the 2-D layout)",
    )
    parser.add_argument(
        "--uv",
        action="store_true",
        help="one row per mesh: its views, then a checkerboard-textured view and the 2-D UV layout "
        "(the file's own UVs, else its islands unwrapped as generate writes them)",
    )
    parser.add_argument("--panel", type=int, default=400, help="size of one square panel in pixels")
    parser.add_argument("--titles", nargs="*", help="one title per mesh (default: the file names)")
    parser.add_argument(
        "--metrics", type=pathlib.Path, metavar="WORKDIR", help="plot WORKDIR/metrics.jsonl instead"
    )
    return parser


def load_for_render(path: pathlib.Path):
    """load_mesh with the file's UVs; a file whose vt lines cannot be read is drawn without them.
    Raises MeshLoadError for a file that cannot be read at all."""
    try:
        return load_mesh(path, uvs=True)
    except MeshLoadError:
        return load_mesh(path)


def render_meshes(
    meshes, out, titles, views=DEFAULT_VIEWS, panel: int = 400, uv: bool = False
) -> pathlib.Path:
    """The mesh picture of the CLI: ``meshes`` side by side, one row per view (``uv``: one row per
    mesh with its views, a checkerboard view and the UV layout) → the PNG written at ``out``."""
    views = list(views)
    if uv:
        views += [v for v in ("checker", "uv") if v not in views]
    return save_png(mesh_grid(meshes, titles, views, panel, row_per_mesh=uv), out)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    problem = None if args.out is None else output_path_problem(args.out, suffix=".png")
    if problem:
        parser.error(f"--out {args.out}: {problem}")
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
    unknown = [v for v in views if v not in PANELS]
    if unknown or not views:
        parser.error(f"--views: unknown view(s) {unknown}; choose from {', '.join(PANELS)}")
    if args.panel < 32:
        parser.error(f"--panel must be >= 32 pixels, got {args.panel}")
    titles = args.titles or [p.name for p in args.meshes]
    if len(titles) != len(args.meshes):
        parser.error(f"--titles has {len(titles)} entries for {len(args.meshes)} meshes")
    meshes = []
    for path in tqdm(args.meshes, desc="load", unit="mesh", disable=not sys.stderr.isatty(), file=sys.stderr):
        try:
            meshes.append(load_for_render(path))
        except MeshLoadError as err:
            print(f"error: {err}", file=sys.stderr)
            return 2
    print(render_meshes(meshes, args.out, titles, views, args.panel, uv=args.uv))
    return 0


if __name__ == "__main__":
    sys.exit(main())
