"""The retrieval baseline: the training mesh (any of its 4 quarter turns) nearest to a cloud by
Chamfer distance — a 128-point Chamfer over the whole bank (jitted), then exact Chamfer with the
full cloud over the shortlist (worker processes)."""

from __future__ import annotations

import numpy as np

from benchmarks.generalize.splits import turned_mesh

COARSE_POINTS = 128
RETRIEVAL_SAMPLES = 8192  # surface samples of a shortlisted candidate for its exact Chamfer


def retrieval_bank(source, seed: int):
    """[(source id, quarter turns)], (B, COARSE_POINTS, 3) float32 samples of every training mesh
    in each of its 4 quarter turns, normalized like the pipeline."""
    from sato_jax.data.pipeline import rotate_z
    from sato_jax.mesh import normalize_vertices, sample_surface

    keys, samples = [], []
    rng = np.random.default_rng([seed, 7])
    for i in source.splits()["train"]:
        mesh = source.load(int(i))
        for k in range(4):
            v = normalize_vertices(rotate_z(mesh.vertices, k))
            samples.append(sample_surface(v, mesh.faces, COARSE_POINTS, rng)[0].astype(np.float32))
            keys.append((int(i), k))
    return keys, np.stack(samples)


def coarse_chamfer_chunks(q, bank_chunks):
    """(Q, 3), (N, C, P, 3) → (N*C,) symmetric mean nearest-neighbour distances (jitted below)."""
    import jax
    import jax.numpy as jnp

    def one_chunk(c):
        # |q|² + |c|² - 2q·c in float32: ~50x faster here than differences, but it cancels for
        # near-identical clouds (absolute error ~3e-4). Fine for a shortlist: the exact float64
        # KD-tree Chamfer decides among the shortlisted candidates.
        d2 = (
            (q * q).sum(-1)[None, :, None] + (c * c).sum(-1)[:, None, :] - 2 * jnp.einsum("qd,bpd->bqp", q, c)
        )
        d = jnp.sqrt(jnp.maximum(d2, 0.0))
        return (d.min(2).mean(1) + d.min(1).mean(1)) / 2

    return jax.lax.map(one_chunk, bank_chunks).reshape(-1)


def coarse_chamfer(query: np.ndarray, bank: np.ndarray, run=None, chunk: int = 1024) -> np.ndarray:
    """Symmetric mean nearest-neighbour distance of query (Q, 3) to every bank cloud (B, P, 3): (B,).

    Jitted (XLA fuses the pairwise distances into the two min-reductions); the bank is padded to a multiple of ``chunk`` and mapped chunk by chunk. ``run``:
    ``jax.jit(coarse_chamfer_chunks)``, built once by the caller so that it compiles once.
    """
    import jax
    import jax.numpy as jnp

    run = run or jax.jit(coarse_chamfer_chunks)
    pad = -len(bank) % chunk
    padded = np.concatenate([bank, np.repeat(bank[:1], pad, axis=0)]) if pad else bank
    chunks = jnp.asarray(padded, jnp.float32).reshape(-1, chunk, *bank.shape[1:])
    return np.asarray(run(jnp.asarray(query, jnp.float32), chunks))[: len(bank)]


def candidate_chamfers(job) -> np.ndarray:
    """Exact Chamfer of one cloud to each of its shortlisted bank entries, (S,) float64; runs in a
    worker. Candidate (i, k)'s surface samples come from ``default_rng([seed, 11, i, k])``, so its
    distance does not depend on the shortlist it is in (a wider shortlist only adds candidates)."""
    from sato_jax.data.sources import ParametricSource
    from sato_jax.sampling.rerank import cloud_chamfer

    cloud_xyz, candidates, parametric_cfg, seed = job
    source = ParametricSource(parametric_cfg)
    out = np.zeros(len(candidates))
    for j, (i, k) in enumerate(candidates):
        out[j] = cloud_chamfer(
            cloud_xyz, turned_mesh(source, i, k), RETRIEVAL_SAMPLES, np.random.default_rng([seed, 11, i, k])
        )
    return out


def shortlists(points: np.ndarray, keys, bank, depth: int, source, seed: int, run, coarse_run):
    """Per cloud of ``points`` (N, P, C): its ``depth`` nearest bank entries by the coarse pass, in
    coarse order, and their exact Chamfer distances: [([(i, k)], (depth,) float64)]."""
    listed = []
    for cloud in points:
        coarse = coarse_chamfer(cloud[:COARSE_POINTS, :3], bank, coarse_run)
        listed.append([keys[j] for j in np.argsort(coarse, kind="stable")[:depth]])
    jobs = [
        (cloud[:, :3].astype(np.float64), cands, source.cfg, seed) for cloud, cands in zip(points, listed)
    ]
    return list(zip(listed, run(candidate_chamfers, jobs)))


def retrieved_within(listed, size: int) -> list[tuple[int, int, float]]:
    """(source id, quarter turns, exact Chamfer) of the nearest among each cloud's first ``size``."""
    out = []
    for cands, dists in listed:
        j = int(np.argmin(dists[:size]))
        out.append((*cands[j], float(dists[j])))
    return out
