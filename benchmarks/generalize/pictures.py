"""The benchmark's pictures: the GT / ours / retrieval grid, median F1 against face count per family,
and each family's validation curve over the checkpoints."""

from __future__ import annotations

import numpy as np


def write_grid(path, rows) -> None:
    """rows: [(title, gt Mesh, ours Mesh | None, retrieved Mesh)] → PNG, one row per scored mesh."""
    from sato_jax.eval import pictures
    from sato_jax.mesh import Mesh

    empty = Mesh(np.zeros((0, 3)), np.zeros((0, 4), dtype=np.int64))
    panel = 260
    fig = pictures.plt.figure(
        figsize=(3 * panel / pictures.DPI, len(rows) * panel / pictures.DPI),
        dpi=pictures.DPI,
        facecolor=pictures.BACKGROUND,
    )
    for r, (title, gt, ours, retrieved) in enumerate(rows):
        for c, (mesh, label) in enumerate(((gt, f"GT {title}"), (ours, "ours"), (retrieved, "retrieval"))):
            ax = fig.add_subplot(len(rows), 3, 3 * r + c + 1, projection="3d")
            pictures.draw_mesh(ax, mesh if mesh is not None else empty, "iso", title=label if c else title)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.98, wspace=0, hspace=0.12)
    pictures.save_png(fig, path)


def grid_rows(rows, stems, meshes_of, per_family: int) -> list:
    """The ``write_grid`` rows of the first ``per_family`` scored meshes of each family, families in
    order of first appearance. rows: the final split's mesh rows; stems: aligned with them;
    meshes_of(n) → (gt, ours or None where the draw did not decode, retrieved) of row n."""
    shown = []
    for family in dict.fromkeys(r["family"] for r in rows):
        shown += [n for n, r in enumerate(rows) if r["family"] == family][:per_family]
    return [
        (
            f"{stems[n]}: F1 ours {rows[n]['model_f1']:.2f} / retr. {rows[n]['retrieval_f1']:.2f}",
            *meshes_of(n),
        )
        for n in shown
    ]


def write_faces_plot(path, rows, families, split: str) -> None:
    """Median F1 against the ground truth's face count, one panel per family and one for all:
    single draw, best-of-K and retrieval (the held-out rows' ``gt_faces`` / ``*_f1``)."""
    from sato_jax.eval import pictures

    series = (("single_f1", "single draw", "#d62728"), ("model_f1", "best of K", "#1f77b4"))
    series += (("retrieval_f1", "retrieval", "#7f7f7f"),)
    panels = [*families, "all"]
    cols = 4
    fig, axes = pictures.plt.subplots(
        (len(panels) + cols - 1) // cols,
        cols,
        figsize=(12, 3 * ((len(panels) + cols - 1) // cols)),
        squeeze=False,
    )
    for ax, family in zip(axes.flat, panels):
        sub = [r for r in rows if family in ("all", r["family"])]
        counts = sorted({r["gt_faces"] for r in sub})
        for key, label, color in series:
            medians = [np.median([r[key] for r in sub if r["gt_faces"] == c]) for c in counts]
            ax.plot(counts, medians, "o-", color=color, label=label, markersize=4)
        ax.set_title(f"{family} ({len(sub)} {split})", fontsize=9)
        ax.set_ylim(0, 1)
        ax.set_xlabel("faces (ground truth)", fontsize=8)
        ax.set_ylabel("median F1", fontsize=8)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
    for ax in list(axes.flat)[len(panels) :]:
        ax.axis("off")
    axes.flat[0].legend(fontsize=7)
    fig.tight_layout()
    pictures.save_png(fig, path)


def write_checkpoint_plot(
    path, curve: dict, retrieval: dict | None, temperature: float, top_p: float
) -> None:
    """Per family against the checkpoint step (``curve``: {step: ``_score_single_draws`` dict}), the
    validation single draw's median F1 (each family's retrieval median on validation dashed where
    measured: ``retrieval`` {family: F1}, the chosen shortlist's), its median vertex error in grid
    cells (F1's tolerance, 1.5 cells, dotted) and the fraction of draws with the right triangle
    count — each panel whose field the curve holds."""
    from sato_jax.eval import pictures

    steps = sorted(curve)
    families = list(curve[steps[-1]]["validation_family_single_draw_median_f1"])
    panels = (
        ("validation_family_single_draw_median_f1", "median F1", "dashed: retrieval"),
        ("validation_family_vertex_error_cells", "median vertex error, grid cells", "dotted: F1's tolerance"),
        ("validation_family_same_triangle_count", "draws with the right triangle count", ""),
    )
    panels = tuple(panel for panel in panels if panel[0] in curve[steps[-1]])
    colors = pictures.plt.get_cmap("tab10")
    fig, axes = pictures.plt.subplots(1, len(panels), figsize=(5 * len(panels), 3.8), squeeze=False)
    axes = axes[0]
    for ax, (key, label, note) in zip(axes, panels):
        for c, family in enumerate(families):
            values = [curve[s][key].get(family) for s in steps]
            ax.plot(steps, [np.nan if v is None else v for v in values], "o-", color=colors(c), label=family)
            if key.endswith("median_f1") and retrieval and retrieval.get(family) is not None:
                ax.axhline(retrieval[family], color=colors(c), linestyle="--", linewidth=1)
        ax.set_title(f"{label}{'; ' + note if note else ''}", fontsize=9)
        ax.set_xlabel("checkpoint step", fontsize=8)
        ax.set_xticks(steps)
        ax.tick_params(labelsize=7)
        ax.grid(alpha=0.3)
        if key.endswith("_cells"):
            ax.set_yscale("log")
            ax.axhline(1.5, color="black", linestyle=":", linewidth=1)
        else:
            ax.set_ylim(0, 1.02)
    axes[0].legend(fontsize=7, ncol=2)
    fig.suptitle(f"validation single draw per family (T {temperature}, top-p {top_p})", fontsize=10)
    fig.tight_layout()
    pictures.save_png(fig, path)
