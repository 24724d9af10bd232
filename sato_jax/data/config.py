"""Data section of the config (SPEC §3)."""

from __future__ import annotations

import dataclasses
from typing import Literal, Optional


@dataclasses.dataclass
class FilterConfig:
    """Paper Sec. 4.4.2 filters; every threshold is a config value."""

    min_faces: int = 500
    max_faces: int = 16000
    max_vertex_face_ratio: float = 1.0
    min_islands: int = 10  # UV configs only
    max_islands: int = 300  # UV configs only
    reject_non_manifold: bool = True


@dataclasses.dataclass
class ProceduralConfig:
    """Built-in procedural dataset (no download)."""

    num_meshes: int = 256
    families: list[str] = dataclasses.field(default_factory=list)  # empty = all
    quad: bool = True  # quad meshes (triangulated when mode == "tri")


@dataclasses.dataclass
class DataConfig:
    source: Literal["procedural", "directory", "arrayrecord"] = "procedural"
    path: str = ""
    mode: Literal["tri", "quad"] = "tri"
    uv: bool = False
    window: int = 9216
    num_points: int = 81920
    batch_size: Optional[int] = None  # per process; None = train.batch_size / process_count
    seed: int = 0
    worker_count: int = 0  # 0 = in-process
    eval_fraction: float = 0.05  # held-out split
    filters: FilterConfig = dataclasses.field(default_factory=FilterConfig)
    procedural: ProceduralConfig = dataclasses.field(default_factory=ProceduralConfig)

    def validate(self):
        if self.source != "procedural" and not self.path:
            raise ValueError(f"data.path must be set when data.source={self.source!r}")
        if self.window < 2:
            raise ValueError("data.window must be >= 2")
