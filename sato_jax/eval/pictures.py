"""Headless pictures (matplotlib Agg): meshes as shaded wireframes coloured by UV island, laid out
as a grid (one column per mesh, one row per view), and training-loss curves from metrics.jsonl.

Quads are drawn as quads (each face is one polygon of its own corner count in a Poly3DCollection).
"""

from __future__ import annotations

import colorsys
import json
import pathlib
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")  # headless; must precede pyplot.

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

from sato_jax.mesh import Mesh  # noqa: E402

# (elevation, azimuth) in degrees; z is up (SPEC §2.1), the front looks along +y.
VIEWS = {
    "front": (10.0, -90.0),
    "side": (10.0, 0.0),
    "back": (10.0, 90.0),
    "top": (89.9, -90.0),
    "iso": (25.0, -60.0),
}
DEFAULT_VIEWS = ("front", "side", "iso")
BACKGROUND = (1.0, 1.0, 1.0)
DPI = 100


def island_colors(face_island: np.ndarray | None, num_faces: int) -> np.ndarray:
    """(F, 3) float RGB per face: a distinct hue per island (golden-ratio hue steps, so the same id
    always gets the same colour), one neutral grey when there are no island ids."""
    if face_island is None:
        return np.tile([0.72, 0.74, 0.78], (num_faces, 1))
    _, index = np.unique(np.asarray(face_island), return_inverse=True)
    palette = np.array(
        [colorsys.hsv_to_rgb((k * 0.61803398875) % 1.0, 0.55, 0.95) for k in range(int(index.max()) + 1)]
    )
    return palette[index]


def _view_direction(elev: float, azim: float) -> np.ndarray:
    e, a = np.radians(elev), np.radians(azim)
    return np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])


def _polygons(vertices: np.ndarray, faces: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
    """Faces as (k, 3) corner arrays (k = 3 or 4) and (F, 3) unit normals (Newell's method)."""
    corners = vertices[np.where(faces >= 0, faces, faces[:, :1])]  # (F, 4, 3); pad repeats corner 0
    nxt = np.roll(corners, -1, axis=1)
    normal = np.cross(corners, nxt).sum(axis=1)
    normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-300)[:, None]
    is_quad = faces[:, 3] >= 0
    polygons = [c if q else c[:3] for c, q in zip(corners, is_quad)]
    return polygons, normal


def draw_mesh(
    ax, mesh: Mesh, view: str = "iso", wire_width: float | None = None, title: str | None = None
) -> None:
    """Draw `mesh` (normalized to the unit box) into a 3-D axes `ax` from the named view: faces in
    island colours shaded by |normal . view| (two-sided: winding is not trusted), dark edges.
    wire_width None thins the edges as the face count grows, so dense meshes do not turn black."""
    if view not in VIEWS:
        raise ValueError(f"unknown view {view!r}; choose from {sorted(VIEWS)}")
    elev, azim = VIEWS[view]
    faces = np.asarray(mesh.faces, dtype=np.int64)
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    ax.set_axis_off()
    ax.view_init(elev=elev, azim=azim)
    lim = 0.55
    ax.set_xlim(-lim, lim), ax.set_ylim(-lim, lim), ax.set_zlim(-lim, lim)
    ax.set_box_aspect((1, 1, 1), zoom=1.45)
    if title:
        ax.set_title(title, fontsize=9)
    if len(faces) == 0 or len(vertices) == 0:
        ax.text2D(0.5, 0.5, "empty mesh", transform=ax.transAxes, ha="center", color="red")
        return
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    vertices = (vertices - (lo + hi) / 2) / max(float(np.max(hi - lo)), 1e-300)
    if wire_width is None:
        wire_width = float(np.clip(0.3 * np.sqrt(3000.0 / len(faces)), 0.05, 0.3))
    polygons, normals = _polygons(vertices, faces)
    shade = 0.35 + 0.65 * np.abs(normals @ _view_direction(elev, azim))
    colors = island_colors(mesh.face_island, len(faces)) * shade[:, None]
    collection = Poly3DCollection(
        polygons, facecolors=colors, edgecolors=(0.1, 0.1, 0.12), linewidths=wire_width
    )
    ax.add_collection3d(collection)


def mesh_grid(
    meshes: Sequence[Mesh], titles: Sequence[str], views: Sequence[str] = DEFAULT_VIEWS, panel_px: int = 400
) -> plt.Figure:
    """Figure of len(views) rows x len(meshes) columns, each panel panel_px square (pixels at DPI)."""
    if not meshes:
        raise ValueError("mesh_grid needs at least one mesh")
    rows, cols = len(views), len(meshes)
    fig = plt.figure(figsize=(cols * panel_px / DPI, rows * panel_px / DPI), dpi=DPI, facecolor=BACKGROUND)
    for r, view in enumerate(views):
        for c, (mesh, title) in enumerate(zip(meshes, titles)):
            ax = fig.add_subplot(rows, cols, r * cols + c + 1, projection="3d")
            draw_mesh(ax, mesh, view, title=f"{title} ({view})")
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.95, wspace=0, hspace=0.05)
    return fig


def save_png(fig: plt.Figure, path: str | pathlib.Path) -> pathlib.Path:
    """Write `fig` as a PNG of exactly its figure size in pixels, then close it."""
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, facecolor=fig.get_facecolor(), format="png")
    plt.close(fig)
    return path


def read_metrics_jsonl(path: str | pathlib.Path) -> tuple[dict[str, np.ndarray], int]:
    """Parse a training metrics.jsonl: lines with "step" and any of "loss", "eval_loss".

    Returns ({name: (K, 2) float64 array of (step, value), sorted by step, the last line winning
    for a repeated step} for "loss" and "eval_loss" when present,
    number of skipped lines: blank, not JSON, no numeric step, or no numeric loss value).
    """
    series: dict[str, list[tuple[float, float]]] = {"loss": [], "eval_loss": []}
    skipped = 0
    for line in pathlib.Path(path).read_text().splitlines():
        try:
            record = json.loads(line)
            step = float(record["step"])
        except (ValueError, KeyError, TypeError):
            skipped += 1
            continue
        found = False
        for name in series:
            value = record.get(name)
            if isinstance(value, (int, float)) and np.isfinite(value):
                series[name].append((step, float(value)))
                found = True
        skipped += not found
    # A resumed run re-logs steps: keep the last value per step, in step order.
    return {k: np.array(sorted(dict(v).items()), dtype=np.float64) for k, v in series.items() if v}, skipped


def loss_curve(workdir: str | pathlib.Path, size_px: tuple[int, int] = (800, 500)) -> plt.Figure:
    """Figure of loss (and eval_loss) against step from WORKDIR/metrics.jsonl, log-scaled y when
    all values are positive. Raises FileNotFoundError / ValueError naming the file when unusable."""
    path = pathlib.Path(workdir) / "metrics.jsonl"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no metrics.jsonl in the workdir")
    series, skipped = read_metrics_jsonl(path)
    if not series:
        raise ValueError(f"{path}: no line has a numeric 'step' and 'loss' or 'eval_loss'")
    fig, ax = plt.subplots(figsize=(size_px[0] / DPI, size_px[1] / DPI), dpi=DPI)
    for name, style in (("loss", "-"), ("eval_loss", "o-")):
        if name in series:
            ax.plot(series[name][:, 0], series[name][:, 1], style, label=name, markersize=3)
    if all(np.all(s[:, 1] > 0) for s in series.values()):
        ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("cross-entropy")
    note = f" ({skipped} lines skipped)" if skipped else ""
    ax.set_title(f"{pathlib.Path(workdir).name}{note}", fontsize=10)
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    return fig


def contact_sheet(
    rows: Sequence[tuple[Mesh | None, Mesh | None, str]], view: str = "iso", panel_px: int = 300
) -> plt.Figure:
    """One row per pair: prediction | ground truth from one view, the row label (e.g. the file name
    and its metrics) as the panel titles. A None mesh (failed to load) draws an empty panel."""
    if not rows:
        raise ValueError("contact_sheet needs at least one row")
    fig = plt.figure(figsize=(2 * panel_px / DPI, len(rows) * panel_px / DPI), dpi=DPI, facecolor=BACKGROUND)
    empty = Mesh(np.zeros((0, 3)), np.zeros((0, 4), dtype=np.int64))
    for r, (pred, gt, label) in enumerate(rows):
        for c, mesh in enumerate((pred, gt)):
            ax = fig.add_subplot(len(rows), 2, 2 * r + c + 1, projection="3d")
            draw_mesh(
                ax, mesh if mesh is not None else empty, view, title=f"pred: {label}" if c == 0 else "gt"
            )
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.97, wspace=0, hspace=0.08)
    return fig
