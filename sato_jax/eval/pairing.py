"""Pair prediction and ground-truth mesh files by name (file stem) for evaluation."""

from __future__ import annotations

import dataclasses
import pathlib

from sato_jax.mesh import MESH_SUFFIXES


@dataclasses.dataclass(frozen=True)
class Pairing:
    """pairs: (pred or None when missing, gt) in gt-name order; unmatched_pred: preds with no gt."""

    pairs: list[tuple[pathlib.Path | None, pathlib.Path]]
    unmatched_pred: list[pathlib.Path]


def mesh_files(directory: pathlib.Path) -> dict[str, pathlib.Path]:
    """Mesh files directly in `directory` by stem. When several share a stem the suffix earliest in
    MESH_SUFFIXES wins (.obj first, since it keeps quads and UV islands)."""
    rank = {s: i for i, s in enumerate(MESH_SUFFIXES)}
    by_stem: dict[str, pathlib.Path] = {}
    for path in sorted(directory.iterdir()):
        suffix = path.suffix.lower()
        if not path.is_file() or suffix not in rank:
            continue
        old = by_stem.get(path.stem)
        if old is None or rank[suffix] < rank[old.suffix.lower()]:
            by_stem[path.stem] = path
    return by_stem


def pair_paths(pred: str | pathlib.Path, gt: str | pathlib.Path) -> Pairing:
    """Pair `pred` with `gt`: two files; a pred file with the same-stem file of a gt directory; or
    two directories, every gt mesh with the same-stem pred (None when the prediction is missing).

    Raises FileNotFoundError naming a path that does not exist, ValueError for a pred directory
    with a gt file or a directory pairing with no gt meshes.
    """
    pred, gt = pathlib.Path(pred), pathlib.Path(gt)
    for name, path in (("--pred", pred), ("--gt", gt)):
        if not path.exists():
            raise FileNotFoundError(f"{name} {path}: no such file or directory")
    if pred.is_file() and gt.is_file():
        return Pairing([(pred, gt)], [])
    if pred.is_dir() and gt.is_file():
        raise ValueError(
            f"--pred {pred} is a directory but --gt {gt} is a file; give two files or two directories"
        )
    gts = mesh_files(gt)
    if not gts:
        raise ValueError(f"--gt {gt}: no mesh files ({', '.join(MESH_SUFFIXES)}) in the directory")
    if pred.is_file():
        if pred.stem not in gts:
            raise ValueError(f"--gt {gt}: no ground truth named {pred.stem}.* for --pred {pred}")
        return Pairing([(pred, gts[pred.stem])], [])
    preds = mesh_files(pred)
    pairs = [(preds.get(stem), path) for stem, path in sorted(gts.items())]
    unmatched = [path for stem, path in sorted(preds.items()) if stem not in gts]
    return Pairing(pairs, unmatched)
