"""Mesh → token sequence: quantize, clean up, extract strips, serialize (SPEC §2)."""

from __future__ import annotations

import dataclasses

import numpy as np

from sato_jax.tokenizer.cleanup import CleanupReport, Mode, prepare_mesh
from sato_jax.tokenizer.serialize import serialize
from sato_jax.tokenizer.strips import extract_strips


@dataclasses.dataclass(frozen=True)
class EncodeReport:
    """What `encode_with_report` did to a mesh.

    cleanup: per-step clean-up counts (`CleanupReport`: vertices merged, faces dropped as degenerate
             or duplicate, faces encoded, islands).
    strips:  number of strips; tokens: sequence length including BOS and EOS.
    clean:   True when no face was dropped and at least one face was encoded.
    """

    mode: str
    uv: bool
    cleanup: CleanupReport
    strips: int
    tokens: int

    @property
    def clean(self) -> bool:
        return self.cleanup.clean

    def to_dict(self) -> dict:
        d = {
            "mode": self.mode,
            "uv": self.uv,
            "strips": self.strips,
            "tokens": self.tokens,
            "clean": self.clean,
        }
        d.update(dataclasses.asdict(self.cleanup))
        return d


def encode_with_report(
    vertices, faces, *, mode: Mode = "tri", face_island=None
) -> tuple[np.ndarray, EncodeReport]:
    """Like `encode`, also returning an `EncodeReport` (for data filters: `report.clean`,
    `report.cleanup.faces_dropped_degenerate`, ...)."""
    mesh = prepare_mesh(vertices, faces, mode=mode, face_island=face_island)
    strips = extract_strips(mesh, mode)
    tokens = serialize(strips, mesh.keys)
    report = EncodeReport(
        mode=mode,
        uv=face_island is not None,
        cleanup=mesh.report,
        strips=len(strips.strip_start),
        tokens=len(tokens),
    )
    return tokens, report


def encode(vertices, faces, *, mode: Mode = "tri", face_island: np.ndarray | None = None) -> np.ndarray:
    """Encode a mesh as a SATO token sequence ``BOS, ..., EOS`` ((T,) int32).

    vertices: (N, 3) float (any scale; normalized and quantized to 512³ here).
    faces: (F, 3) or (F, 4) int vertex indices; -1 in the 4th column marks a triangle.
    mode: "tri" (every quad split along (v0, v2)) or "quad" (quads kept, mixed with triangles).
    face_island: (F,) int UV-island label per face → UV mode (C1uv marks each island's first strip).
    A mesh with no face left after clean-up encodes as ``[BOS, EOS]``. Raises ValueError on bad
    shapes, NaN/inf vertices, out-of-range indices or an unknown mode.
    """
    return encode_with_report(vertices, faces, mode=mode, face_island=face_island)[0]
