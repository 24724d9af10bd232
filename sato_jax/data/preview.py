"""The preview picture of the procedural families: one mesh per family, faces coloured by UV island.

``python -m sato_jax.data.procedural --preview families.png [--seed 3] [--tri]`` runs :func:`main`.
matplotlib and PIL are imported inside :func:`render_preview` only, so the dataset never needs them.
"""

from __future__ import annotations

from collections.abc import Sequence

from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.data.procedural import FAMILIES, generate


def render_preview(path: str, *, seed: int = 3, quad: bool = True) -> None:
    """Save a 3×4 grid picture of one mesh per family, faces coloured by UV island (matplotlib)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    cols = 4
    rows = -(-len(FAMILIES) // cols)
    fig = plt.figure(figsize=(4 * cols, 4 * rows))
    cmap = plt.get_cmap("tab20")
    for k, family in enumerate(FAMILIES):
        mesh = generate(family, seed, quad=quad)
        ax = fig.add_subplot(rows, cols, k + 1, projection="3d")
        polys = [mesh.vertices[row[row >= 0]] for row in mesh.faces]
        colours = [cmap(i % 20) for i in mesh.face_island]
        ax.add_collection3d(Poly3DCollection(polys, facecolors=colours, edgecolors="k", linewidths=0.2))
        lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
        centre, half = (lo + hi) / 2, (hi - lo).max() / 2
        for axis, c in zip("xyz", centre):
            getattr(ax, f"set_{axis}lim")(c - half, c + half)
        ax.set_title(f"{family}: {mesh.num_faces} faces, {mesh.face_island.max() + 1} islands")
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=60)
    plt.close(fig)
    from PIL import Image

    with Image.open(path) as img:  # a 64-colour palette keeps the picture small enough for a repo
        img.convert("RGB").quantize(64).save(path, optimize=True)


def main(argv: Sequence[str] | None = None) -> None:
    import argparse

    p = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m sato_jax.data.preview",
        description="Preview the built-in procedural mesh families.",
    )
    p.add_argument("out", help="output PNG path (one mesh per family, coloured by UV island)")
    p.add_argument("--seed", type=int, default=3, help="mesh seed of every family")
    p.add_argument(
        "--tri", action="store_true", help="show the triangulated variant instead of the quad mesh"
    )
    args = p.parse_args(argv)
    render_preview(args.out, seed=args.seed, quad=not args.tri)
    print(args.out)


if __name__ == "__main__":
    main()
