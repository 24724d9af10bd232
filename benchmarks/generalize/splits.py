"""The benchmark's splits: the strata check of every parameter vector, and the validation / held-out
meshes as scored (a seeded quarter turn, normalized, written as OBJ, the condition cloud read back
from that file)."""

from __future__ import annotations

import pathlib

import numpy as np


def check_split(source) -> dict:
    """Verify the strata rule on every item; the smallest held-out / validation ↔ train distances."""
    from sato_jax.data import parametric

    cfg = source.cfg
    splits = source.splits()
    by_family: dict[str, list[dict]] = {}
    for i in splits["train"]:
        family, params = source.params(int(i))
        parametric.check_split(family, params, "train", cfg.strata)
        by_family.setdefault(family, []).append(params)
    row = {
        "name": "split_check",
        "train_meshes": len(splits["train"]),
        "heldout_meshes": len(splits["heldout"]),
        "validation_meshes": len(splits["validation"]),
        "strata": 2 * cfg.strata,
        "all_train_in_train_strata": True,
    }
    for split in ("heldout", "validation"):
        nearest = []
        for i in splits[split]:
            family, params = source.params(int(i))
            parametric.check_split(family, params, split, cfg.strata)
            nearest.append(
                min(parametric.normalized_param_distance(family, params, t) for t in by_family[family])
            )
        row[f"all_{split}_in_{split}_strata"] = True
        row[f"min_{split}_train_param_distance"] = round(float(min(nearest)), 5) if nearest else None
        row[f"median_{split}_train_param_distance"] = round(float(np.median(nearest)), 5) if nearest else None
    row["bound"] = round(1 / (8 * cfg.strata), 5)  # held-out ↔ train; validation has none
    return row


def turned_mesh(source, i: int, k: int):
    """Training/held-out/validation mesh ``i`` turned by ``k`` quarter turns and normalized, as the
    pipeline augments it (normalizing after the turn equals turning after it for quarter turns)."""
    from sato_jax.data.pipeline import rotate_z
    from sato_jax.mesh import Mesh, normalize_vertices

    mesh = source.load(i)
    return Mesh(normalize_vertices(rotate_z(mesh.vertices, k)), mesh.faces, mesh.face_island)


def mesh_stem(index: int, family: str) -> str:
    """The file stem of a split's mesh ``index`` (its place in the split): "07_prism"; its OBJ files
    are ``<stem>_gt.obj``, ``<stem>_ours.obj``, ``<stem>_retrieved.obj`` in the split's folder."""
    return f"{index:02d}_{family}"


def prepare_split(source, split: str, out_dir: pathlib.Path, num_points: int, seed: int):
    """The meshes of ``split`` as the benchmark scores them: each turned by a seeded quarter turn,
    normalized, written as OBJ, its condition cloud sampled from that file as ``generate --input``
    does. ([dict(id, family, stem, gt, rotation)], (N, P, C) float32 clouds)."""
    from sato_jax.mesh import write_mesh
    from sato_jax.sampling.condition import load_condition_points

    out_dir.mkdir(parents=True, exist_ok=True)
    # held-out keeps the stream of the earlier runs (same quarter turns); validation has its own
    rng = np.random.default_rng([seed, 3] if split == "heldout" else [seed, 3, 1])
    items, clouds = [], []
    for i in source.splits()[split]:
        family, _ = source.params(int(i))
        k = int(rng.integers(0, 4))
        gt = turned_mesh(source, int(i), k)
        stem = mesh_stem(source.locate(int(i))[1], family)
        gt_path = write_mesh(
            out_dir / f"{stem}_gt.obj", gt, f"{split} {source.name(int(i))} rotated {k * 90} deg"
        )
        items.append(dict(id=int(i), family=family, stem=stem, gt=gt, rotation=90 * k))
        clouds.append(load_condition_points(gt_path, num_points, seed=seed))
    return items, np.stack(clouds).astype(np.float32)
