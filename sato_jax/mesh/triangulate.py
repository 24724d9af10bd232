"""Fan triangulation of -1-padded triangle/quad faces."""

from __future__ import annotations

import numpy as np


def triangulate_faces(faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Fan-triangulate (F, 4) faces (-1 padded) → ((T, 3) triangles, (T,) source face index).

    faces: (F, 3) or (F, 4) int; a quad (v0, v1, v2, v3) becomes (v0, v1, v2), (v0, v2, v3), in
    place. Both outputs are int64. Raises ValueError for any other shape.
    """
    faces = np.asarray(faces, dtype=np.int64)
    if faces.ndim != 2 or faces.shape[1] not in (3, 4):
        raise ValueError(f"faces must be (F, 3) or (F, 4), got shape {faces.shape}")
    first = faces[:, :3]
    if faces.shape[1] == 3:
        return first, np.arange(len(faces))
    quads = np.flatnonzero(faces[:, 3] >= 0)
    second = faces[quads][:, [0, 2, 3]]
    tris = np.concatenate([first, second])
    src = np.concatenate([np.arange(len(faces)), quads])
    order = np.argsort(src, kind="stable")
    return tris[order], src[order]
