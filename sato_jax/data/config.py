"""Data section of the config (SPEC §3)."""

from __future__ import annotations

import dataclasses
from typing import Literal


@dataclasses.dataclass
class FilterConfig:
    """Paper Sec. 4.4.2 filters; every threshold is a config value."""

    min_faces: int = 500
    max_faces: int = 16000
    max_vertex_face_ratio: float = 1.0
    min_islands: int = 10  # UV configs only
    max_islands: int = 300  # UV configs only
    reject_non_manifold: bool = True  # an edge used by more than two face sides
    # Unit of min_faces / max_faces / max_vertex_face_ratio: "triangles" counts each polygon as
    # its fan triangulation (a quad = 2), so quad meshes (V ≈ F_quads) are judged like triangle
    # meshes (V ≈ F_tris / 2); "polygons" counts faces as stored.
    count_faces_as: Literal["triangles", "polygons"] = "triangles"
    # Vertices closer than this fraction of the bounding box's longest side are merged first.
    merge_tolerance: float = 1e-8

    def validate(self):
        if not 0 <= self.min_faces <= self.max_faces:
            raise ValueError(f"need 0 <= min_faces <= max_faces, got {self.min_faces}, {self.max_faces}")
        if not 0 <= self.min_islands <= self.max_islands:
            raise ValueError(
                f"need 0 <= min_islands <= max_islands, got {self.min_islands}, {self.max_islands}"
            )
        if self.max_vertex_face_ratio <= 0 or self.merge_tolerance < 0:
            raise ValueError("max_vertex_face_ratio must be > 0 and merge_tolerance >= 0")


@dataclasses.dataclass
class ProceduralConfig:
    """Built-in procedural dataset (no download)."""

    num_meshes: int = 256
    seed: int = 0  # which meshes; data.seed drives shuffling and augmentation
    families: list[str] = dataclasses.field(default_factory=list)  # empty = all
    quad: bool = True  # False: every mesh fan-triangulated at generation (quad mode then sees triangles)

    def validate(self):
        from sato_jax.data.procedural import FAMILIES  # lazy: keeps config import light

        unknown = [f for f in self.families if f not in FAMILIES]
        if unknown:
            raise ValueError(f"unknown procedural families {unknown}; known: {', '.join(FAMILIES)}")
        if self.num_meshes < 1:
            raise ValueError("procedural.num_meshes must be >= 1")


@dataclasses.dataclass
class ParametricConfig:
    """Parametric families with a disjoint held-out split (sato_jax.data.parametric).

    Source items 0..num_train-1 are the train split, the next num_heldout the held-out split
    (held-out parameter strata), the next num_validation the validation split (the outer quarters
    of the held-out strata). The trainer's eval split is validation when num_validation > 0, else
    held-out; data.eval_fraction does not apply to this source.
    """

    num_train: int = 4096
    num_heldout: int = 48
    num_validation: int = 0
    seed: int = 0
    families: list[str] = dataclasses.field(default_factory=list)  # empty = all
    strata: int = 8  # K: each continuous parameter range cut into 2K strata
    quad: bool = True

    def validate(self):
        from sato_jax.data.parametric import FAMILIES  # lazy: keeps config import light

        unknown = [f for f in self.families if f not in FAMILIES]
        if unknown:
            raise ValueError(f"unknown parametric families {unknown}; known: {', '.join(FAMILIES)}")
        if self.num_train < 1 or self.num_heldout < 0 or self.num_validation < 0:
            raise ValueError(
                "parametric.num_train must be >= 1, parametric.num_heldout and num_validation >= 0; got "
                f"{self.num_train}, {self.num_heldout}, {self.num_validation}"
            )
        if self.strata < 2:
            raise ValueError(f"parametric.strata must be >= 2, got {self.strata}")


@dataclasses.dataclass
class DataConfig:
    source: Literal["procedural", "parametric", "directory", "arrayrecord"] = "procedural"
    path: str = ""
    mode: Literal["tri", "quad"] = "tri"
    uv: bool = False
    window: int = 9216
    num_points: int = 81920
    batch_size: int | None = None  # per process; None = train.batch_size / process_count
    seed: int = 0
    worker_count: int = 0  # 0 = in-process (a background thread still prefetches)
    worker_buffer_size: int = 2  # examples each worker process keeps ready
    prefetch: int = 8  # examples read ahead by the in-process prefetch thread(s)
    read_threads: int = 1  # threads of that prefetch, per process / worker
    eval_fraction: float = 0.05  # held-out split (by a seeded permutation of the source)
    # A train iterator that sees this many rejected examples in a row raises (instead of
    # spinning forever on a folder of bad files); 0 = 2 x the shard's length - 1, the fewest that
    # prove no mesh of the shard passes the filters (a shard with one passing mesh never raises).
    max_consecutive_rejects: int = 0
    # Sequence packing (training split only): several meshes per row of `window` tokens, each
    # with its own point cloud (at most `pack_slots` per row); attention, the hourglass's pooling
    # and the condition stay within a mesh (sato_jax.data.packing). The eval split stays unpacked.
    pack: bool = False
    pack_slots: int = 3  # the measured best on configs/generalize.yaml (docs/data.md)
    filters: FilterConfig = dataclasses.field(default_factory=FilterConfig)
    procedural: ProceduralConfig = dataclasses.field(default_factory=ProceduralConfig)
    parametric: ParametricConfig = dataclasses.field(default_factory=ParametricConfig)

    def validate(self):
        builtin = self.source in ("procedural", "parametric")
        if not builtin and not self.path:
            raise ValueError(f"data.path must be set when data.source={self.source!r}")
        if builtin and self.path:
            # Training on built-in meshes while the user named a dataset would be silently wrong.
            raise ValueError(
                f"data.path={self.path!r} is set but data.source is {self.source!r} (built-in meshes, no path): "
                "set data.source to 'directory' or 'arrayrecord', or data.path to ''"
            )
        if self.window < 2:
            raise ValueError("data.window must be >= 2")
        if not 0 <= self.seed < 2**32:
            raise ValueError(f"data.seed must be in [0, 2**32), got {self.seed}")
        if self.num_points < 1:
            raise ValueError("data.num_points must be >= 1")
        if self.batch_size is not None and self.batch_size < 1:
            raise ValueError("data.batch_size must be >= 1 (or null)")
        if self.worker_count < 0 or self.read_threads < 1 or self.prefetch < 0:
            raise ValueError("data.worker_count >= 0, data.read_threads >= 1, data.prefetch >= 0 required")
        if self.pack_slots < 1:
            raise ValueError(f"data.pack_slots must be >= 1, got {self.pack_slots}")
        if not 0.0 <= self.eval_fraction < 1.0:
            raise ValueError(f"data.eval_fraction must be in [0, 1), got {self.eval_fraction}")
