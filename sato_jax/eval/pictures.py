"""Headless pictures (matplotlib Agg): meshes as shaded wireframes coloured by UV island (from any
source `load_mesh` reads: written island ids, UV connectivity), checkerboard-textured views and 2-D
UV layouts, laid out as a grid (one column per mesh and one row per view, or one row per mesh), and
training-loss curves from metrics.jsonl.

Quads are drawn as quads (each face is one polygon of its own corner count in a Poly3DCollection).
"""

from __future__ import annotations

import colorsys
import dataclasses
import json
import pathlib
from collections.abc import Sequence

import matplotlib

matplotlib.use("Agg")  # headless; must precede pyplot.

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from mpl_toolkits.mplot3d.art3d import Poly3DCollection  # noqa: E402

from sato_jax.mesh import Mesh, triangulate_faces  # noqa: E402
from sato_jax.mesh.io import mesh_uv_layout  # noqa: E402
from sato_jax.mesh.uv import parameterize  # noqa: E402

# (elevation, azimuth) in degrees; z is up (SPEC §2.1), the front looks along +y.
VIEWS = {
    "front": (10.0, -90.0),
    "side": (10.0, 0.0),
    "back": (10.0, 90.0),
    "top": (89.9, -90.0),
    "iso": (25.0, -60.0),
}
DEFAULT_VIEWS = ("front", "side", "iso")
PANELS = (*VIEWS, "checker", "uv")  # what mesh_grid draws: the 3-D views, a checker view, the UV layout
CHECKER_CELLS = 24  # checkerboard squares along u and v of the [0, 1]^2 atlas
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
    _setup_3d(ax, elev, azim, title)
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


def mesh_uvs(mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
    """(uvs (M, 2), faces_uv (F, 4)) to draw: the mesh's own UVs when it carries them (a file
    read with ``load_mesh(..., uvs=True)``), else its islands (or the whole mesh as one island)
    parameterized and packed the way `write_mesh` stores them."""
    got = mesh_uv_layout(mesh)
    if got is None:
        layout = parameterize(mesh.vertices, mesh.faces, None)
        got = layout.uvs, layout.faces_uv
    return got


def draw_uv_layout(ax, mesh: Mesh, title: str | None = None) -> None:
    """The 2-D UV charts of `mesh` in [0, 1]^2 (see `mesh_uvs`), faces in island colours."""
    from matplotlib.collections import PolyCollection

    ax.set_aspect("equal")
    ax.set_xlim(-0.02, 1.02), ax.set_ylim(-0.02, 1.02)
    ax.set_axis_off()  # the unit square is drawn instead
    if title:
        ax.set_title(title, fontsize=9)
    if mesh.num_faces == 0:
        ax.text(0.5, 0.5, "empty mesh", ha="center", color="red")
        return
    uvs, faces_uv = mesh_uvs(mesh)
    polygons = [uvs[row[row >= 0]] for row in faces_uv]
    width = float(np.clip(0.3 * np.sqrt(3000.0 / len(polygons)), 0.05, 0.3))
    ax.add_collection(
        PolyCollection(
            polygons,
            facecolors=island_colors(mesh.face_island, mesh.num_faces),
            edgecolors=(0.1, 0.1, 0.12),
            linewidths=width,
        )
    )
    ax.add_patch(plt.Rectangle((0, 0), 1, 1, fill=False, edgecolor=(0.5, 0.5, 0.5), linewidth=0.8))


def checker_triangles(
    mesh: Mesh, cells: int = CHECKER_CELLS, max_triangles: int = 40_000
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The mesh cut into small triangles, each coloured by a checkerboard of `cells` x `cells`
    squares over its UVs → ((K, 3, 3) corners, (K,) int 0/1 checker value, (K,) source face). Each triangle is split
    on an n x n barycentric grid (n as large as `max_triangles` allows, at most 6), so squares show
    through faces larger than a square."""
    uvs, faces_uv = mesh_uvs(mesh)
    triangles, source = triangulate_faces(mesh.faces)
    tri_uv = triangulate_faces(faces_uv)[0]
    p, q = np.asarray(mesh.vertices, np.float64)[triangles], uvs[tri_uv]
    n = int(np.clip(np.sqrt(max_triangles / max(len(triangles), 1)), 1, 6))
    bary = []  # the n*n sub-triangles of the unit triangle, as barycentric corner weights
    for i in range(n):
        for j in range(n - i):
            a, b, c = (i, j), (i + 1, j), (i, j + 1)
            bary.append([a, b, c])
            if i + j < n - 1:
                bary.append([b, (i + 1, j + 1), c])
    ij = np.array(bary, np.float64) / n  # (S, 3, 2)
    weights = np.concatenate([1 - ij.sum(-1, keepdims=True), ij], axis=-1)  # (S, 3, 3)
    corners = np.einsum("skc,tcd->tskd", weights, p).reshape(-1, 3, 3)
    centre_uv = np.einsum("sc,tcd->tsd", weights.mean(1), q).reshape(-1, 2)
    checker = (np.floor(centre_uv * cells).astype(np.int64).sum(axis=1) % 2).astype(np.int64)
    return corners, checker, np.repeat(source, len(ij))


def draw_checker(ax, mesh: Mesh, view: str = "iso", title: str | None = None) -> None:
    """`mesh` from the named view with a checkerboard texture through its UVs (see
    `checker_triangles`), tinted by island: even squares stay distorted as the UV map is."""
    elev, azim = VIEWS[view]
    _setup_3d(ax, elev, azim, title)
    if mesh.num_faces == 0:
        ax.text2D(0.5, 0.5, "empty mesh", transform=ax.transAxes, ha="center", color="red")
        return
    vertices = np.asarray(mesh.vertices, np.float64)
    lo, hi = vertices.min(axis=0), vertices.max(axis=0)
    scaled = dataclasses.replace(
        mesh, vertices=(vertices - (lo + hi) / 2) / max(float(np.max(hi - lo)), 1e-300)
    )
    corners, checker, face = checker_triangles(scaled)
    normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
    normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-300)[:, None]
    shade = 0.35 + 0.65 * np.abs(normal @ _view_direction(elev, azim))
    tint = island_colors(mesh.face_island, mesh.num_faces)[face]
    colors = np.where(checker[:, None] == 1, tint * 0.35, 0.25 + 0.75 * tint) * shade[:, None]
    ax.add_collection3d(Poly3DCollection(list(corners), facecolors=colors, edgecolors="none"))


def _setup_3d(ax, elev: float, azim: float, title: str | None) -> None:
    ax.set_axis_off()
    ax.view_init(elev=elev, azim=azim)
    lim = 0.55
    ax.set_xlim(-lim, lim), ax.set_ylim(-lim, lim), ax.set_zlim(-lim, lim)
    ax.set_box_aspect((1, 1, 1), zoom=1.45)
    if title:
        ax.set_title(title, fontsize=9)


def _draw_panel(fig, rows: int, cols: int, index: int, mesh: Mesh, view: str, title: str) -> None:
    if view == "uv":
        draw_uv_layout(fig.add_subplot(rows, cols, index), mesh, title=f"{title} (UV layout)")
    elif view == "checker":
        draw_checker(fig.add_subplot(rows, cols, index, projection="3d"), mesh, title=f"{title} (checker)")
    else:
        draw_mesh(fig.add_subplot(rows, cols, index, projection="3d"), mesh, view, title=f"{title} ({view})")


def mesh_grid(
    meshes: Sequence[Mesh],
    titles: Sequence[str],
    views: Sequence[str] = DEFAULT_VIEWS,
    panel_px: int = 400,
    row_per_mesh: bool = False,
) -> plt.Figure:
    """Figure of len(views) rows x len(meshes) columns (transposed with row_per_mesh: one row per
    mesh, its views side by side), each panel panel_px square (pixels at DPI). Views are the names
    of `VIEWS` plus "checker" (checkerboard through the UVs, iso view) and "uv" (the 2-D layout)."""
    if not meshes:
        raise ValueError("mesh_grid needs at least one mesh")
    unknown = [v for v in views if v not in PANELS]
    if unknown:
        raise ValueError(f"unknown view(s) {unknown}; choose from {list(PANELS)}")
    rows, cols = (len(meshes), len(views)) if row_per_mesh else (len(views), len(meshes))
    fig = plt.figure(figsize=(cols * panel_px / DPI, rows * panel_px / DPI), dpi=DPI, facecolor=BACKGROUND)
    for r, view in enumerate(views):
        for c, (mesh, title) in enumerate(zip(meshes, titles)):
            index = c * cols + r + 1 if row_per_mesh else r * cols + c + 1
            _draw_panel(fig, rows, cols, index, mesh, view, title)
    fig.subplots_adjust(left=0, right=1, bottom=0, top=0.95, wspace=0.02, hspace=0.08)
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
