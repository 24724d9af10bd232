"""The model's draws: K sequences per cloud in one sampler batch, decoded to meshes, their Chamfer
distances to the input cloud and the best-of-K pick (the input cloud only, as ``generate
--best-of`` does)."""

from __future__ import annotations

import numpy as np


def sample_draws(cfg, params, points, draws: int, temperature: float, top_p: float, args):
    """``draws`` sequences per cloud in one batch, decoded: ([Mesh | None] with row c * N + n the
    draw c of cloud n — so rows :N are what a single-draw run samples — and the sampler result)."""
    from sato_jax.sampling.sampler import Sampler

    result = Sampler(cfg.model).generate(
        params,
        np.tile(points, (draws, 1, 1)),
        temperature=temperature,
        top_p=top_p,
        max_tokens=cfg.model.window,
        seed=args.seed,
        uv=cfg.data.uv,
        chunk_tokens=args.chunk_tokens,
        progress=not args.no_progress,
    )
    return decode_rows(result, cfg.data.mode), result


def decode_rows(result, mode: str):
    """[Mesh | None] per row of a sampler result (None: the sequence decodes to no face)."""
    from sato_jax.tokenizer import decode

    meshes = []
    for i in range(len(result.lengths)):
        tokens = result.tokens[i, : result.lengths[i]]
        try:
            mesh = decode(tokens, mode=mode).to_mesh(repair=True)
        except ValueError:
            mesh = None
        meshes.append(mesh if mesh is not None and mesh.num_faces > 0 else None)
    return meshes


def draw_distances(meshes, points, draws: int, seed: int) -> np.ndarray:
    """[N, draws] Chamfer distances of each cloud's draws to the cloud (inf: nothing decoded)."""
    from sato_jax.sampling.rerank import pick_nearest

    count = len(points)
    return np.stack(
        [pick_nearest(points[n, :, :3], meshes[n::count][:draws], seed=seed)[1] for n in range(count)]
    )


def best_of_picks(distances: np.ndarray, k: int) -> np.ndarray:
    """(N,) int: per cloud the draw among its first ``k`` nearest to the cloud (ties: the first)."""
    return np.argmin(distances[:, :k], axis=1)
