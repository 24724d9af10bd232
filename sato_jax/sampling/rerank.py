"""Best-of-K selection: of K sequences drawn for one condition cloud, keep the decoded mesh whose
surface lies nearest to that cloud.

The score is the symmetric Chamfer distance between the cloud's xyz and ``num_samples`` points
sampled on the candidate's surface, both in the token frame (SPEC §2.1: the sampler's condition and
the decoder's vertices share it). It reads only the input cloud — never a reference mesh — so it is
an inference procedure, like the retrieval baseline's nearest-by-Chamfer choice over its whole bank.
A candidate that decoded to nothing, or to faces without area, scores ``inf``.
"""

from __future__ import annotations

import numpy as np

from sato_jax.mesh import Mesh, chamfer_distance, has_area, sample_surface

DEFAULT_RERANK_SAMPLES = 8192


def cloud_chamfer(
    cloud_xyz: np.ndarray, mesh: Mesh | None, num_samples: int, rng: np.random.Generator
) -> float:
    """Chamfer distance of the cloud (P, 3) to ``num_samples`` area-uniform samples of ``mesh``
    (float; ``inf`` when the mesh is missing or has no area)."""
    if mesh is None or mesh.num_faces == 0 or not has_area(mesh.vertices, mesh.faces):
        return float("inf")
    surface = sample_surface(mesh.vertices, mesh.faces, num_samples, rng)[0]
    return chamfer_distance(cloud_xyz, surface)


def pick_nearest(
    cloud_xyz: np.ndarray,
    candidates: list[Mesh | None],
    num_samples: int = DEFAULT_RERANK_SAMPLES,
    seed: int = 0,
) -> tuple[int, np.ndarray]:
    """(index of the candidate nearest to the cloud, distances [K] float64).

    cloud_xyz: (P, 3) float, the condition's points; candidates: K decoded meshes (None: no face).
    Candidate k's surface samples come from ``default_rng([seed, k])``, so a distance does not
    depend on the other candidates. Ties go to the lowest index; when every distance is ``inf``
    the first candidate is returned.
    """
    if not candidates:
        raise ValueError("pick_nearest needs at least one candidate")
    if num_samples < 1:
        raise ValueError(f"num_samples must be >= 1, got {num_samples}")
    cloud_xyz = np.asarray(cloud_xyz, dtype=np.float64)
    distances = np.array(
        [
            cloud_chamfer(cloud_xyz, mesh, num_samples, np.random.default_rng([seed, k]))
            for k, mesh in enumerate(candidates)
        ]
    )
    return int(np.argmin(distances)), distances
