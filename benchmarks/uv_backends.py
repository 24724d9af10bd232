"""UV distortion of the same islands under LSCM and Blender's angle-based unwrap, next to the artist UVs.

    python -m benchmarks.uv_backends [--meshes a.obj,b.obj] [--clean] [--backends lscm,bpy,xatlas]
                                     [--repeats 3]

One JSON object per line on stdout, per shared mesh with UVs (SATO_SHARED_MESHES) and per backend:
the mesh's own vt islands (`load_mesh`), unwrapped by the backend (one chart per island for lscm;
seams on island boundaries + ``bpy.ops.uv.unwrap(method="ANGLE_BASED")`` for bpy) and scored by
`unwrap_distortion` (per-island normalization, area-weighted medians), plus the "artist" row: the
file's own UVs (`artist_uv_distortion`). ``--clean`` runs the PyMeshLab clean-up first (the paper's
protocol). A backend that is not installed (bpy) gives a record with ``skipped`` and the reason.
Unwrap time: one untimed call, then ``--repeats`` (>= 3) timed calls, as ``seconds_median``,
``seconds_min`` and ``seconds_max`` (``benchmarks.timing``); the distortion is the last call's.
"""

from __future__ import annotations

import argparse
import os
import pathlib

from benchmarks.jsonl import emit
from benchmarks.timing import require_repeats, time_runs
from sato_jax.cli_help import DefaultsHelpFormatter
from sato_jax.eval.distortion import METRIC_NAMES, artist_uv_distortion
from sato_jax.eval.unwrap import bpy_available, unwrap, unwrap_distortion
from sato_jax.mesh import load_mesh

SHARED = pathlib.Path(
    os.environ.get("SATO_SHARED_MESHES", pathlib.Path(__file__).resolve().parents[2] / "shared" / "meshes")
)
DEFAULT_MESHES = (
    "spot_quadrangulated.obj",
    "spot_triangulated.obj",
    "spot_control_mesh.obj",
    "bob_tri.obj",
    "avocado.obj",
    "makehuman_base.obj",
    "makehuman_hair_bob01.obj",
    "kenney_lanternDouble.obj",
    "pizza.obj",
)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(
        formatter_class=DefaultsHelpFormatter,
        prog="python -m benchmarks.uv_backends",
        description=__doc__.split("\n")[0],
    )
    p.add_argument("--meshes", default=",".join(DEFAULT_MESHES), help="comma-separated shared mesh names")
    p.add_argument("--backends", default="lscm,bpy", help="comma-separated: lscm, bpy, xatlas")
    p.add_argument("--clean", action="store_true", help="PyMeshLab clean-up before unwrapping")
    p.add_argument(
        "--repeats", type=int, default=3, help="timed unwraps per backend, >= 3, after one untimed one"
    )
    args = p.parse_args(argv)
    require_repeats(p, args.repeats)
    have_bpy = bpy_available()  # before pymeshlab (--clean): bpy fails to load after it
    for name in args.meshes.split(","):
        path = SHARED / name
        if not path.is_file():
            emit(mesh=name, skipped=f"not found: {path}")
            continue
        mesh = load_mesh(path)
        if mesh.face_island is None:
            emit(mesh=name, skipped="no UVs")
            continue
        base = {"mesh": name, "faces": mesh.num_faces, "clean": args.clean}
        artist = artist_uv_distortion(path).as_dict()
        emit(**base, backend="artist", **{k: artist[k] for k in METRIC_NAMES})
        if args.clean:
            from sato_jax.eval.clean import clean_mesh

            mesh, report = clean_mesh(mesh)
            base["clean_faces"] = report["faces"]
        base["islands"] = int(len(set(mesh.face_island.tolist())))
        for backend in args.backends.split(","):
            if backend == "bpy" and not have_bpy:
                emit(**base, backend=backend, skipped="bpy is not importable (pip install bpy)")
                continue
            runs = time_runs(lambda mesh=mesh, backend=backend: unwrap(mesh, backend), args.repeats)
            layout = runs.result
            got = unwrap_distortion(mesh, layout).as_dict()
            emit(
                **base,
                backend=backend,
                charts=layout.num_charts,
                **runs.wall_stats.fields("seconds"),
                repeats=args.repeats,
                **{k: got[k] for k in METRIC_NAMES},
                flipped=got["flipped"],
                degenerate_uv=got["degenerate_uv"],
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
