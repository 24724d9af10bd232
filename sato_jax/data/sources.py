"""Random-access mesh sources: built-in procedural and parametric meshes, mesh files, ArrayRecord shards.

Every source has ``len(source)``, ``source.name(i)`` (a stable string for reports) and
``source.load(i) -> Mesh``, which raises :class:`MeshLoadError` for an unreadable item.
Sources are small picklable objects (worker processes get a copy), and open files lazily.
A source may define ``splits()`` ({"train", "eval"} → item ids) to fix its own split (the
parametric one does: held-out parameter strata); others are split by ``data.eval_fraction``.
`make_source` raises :class:`DataError` (one line naming data.path) when the data cannot be found.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from sato_jax.data.config import DataConfig, ParametricConfig
from sato_jax.data.procedural import procedural_mesh
from sato_jax.data.records import list_shards, read_records, record_to_mesh
from sato_jax.mesh import MESH_SUFFIXES, Mesh, load_mesh


class DataError(ValueError):
    """The configured data cannot feed training: a missing data.path, no mesh or shard in it, an
    empty split, or a source whose every mesh is rejected. The message is one line naming it."""


class AllRejectedError(DataError, RuntimeError):
    """Every example in a row was rejected (filters or unreadable files): the source gives nothing."""


class ProceduralSource:
    """``num_meshes`` procedural meshes; mesh i is family ``families[i % len]`` seeded by (seed, i)."""

    def __init__(self, num_meshes: int, *, seed: int = 0, families: Sequence[str] = (), quad: bool = True):
        self.num_meshes, self.seed, self.families, self.quad = num_meshes, seed, tuple(families), quad

    def __len__(self) -> int:
        return self.num_meshes

    def name(self, index: int) -> str:
        from sato_jax.data.procedural import FAMILIES

        names = self.families or FAMILIES
        return f"procedural:{names[index % len(names)]}:{self.seed}:{index}"

    def load(self, index: int) -> Mesh:
        return procedural_mesh(index, seed=self.seed, families=self.families, quad=self.quad)


class ParametricSource:
    """Parametric meshes (sato_jax.data.parametric): items 0..num_train-1 train, then held-out,
    then validation."""

    def __init__(self, cfg: ParametricConfig):
        self.cfg = cfg

    def __len__(self) -> int:
        return self.cfg.num_train + self.cfg.num_heldout + self.cfg.num_validation

    def _starts(self) -> dict[str, int]:
        return {
            "train": 0,
            "heldout": self.cfg.num_train,
            "validation": self.cfg.num_train + self.cfg.num_heldout,
        }

    def splits(self) -> dict[str, np.ndarray]:
        """The split is the source's own (disjoint parameter strata), not a permutation.

        {"train", "heldout", "validation"} → item ids (int64); "eval" (what the trainer evaluates) is
        validation when the config has one, else held-out.
        """
        sizes = {"train": self.cfg.num_train, "heldout": self.cfg.num_heldout}
        sizes["validation"] = self.cfg.num_validation
        ids = {
            name: np.arange(start, start + sizes[name], dtype=np.int64)
            for name, start in self._starts().items()
        }
        ids["eval"] = ids["validation"] if self.cfg.num_validation else ids["heldout"]
        return ids

    def locate(self, index: int) -> tuple[str, int]:
        """(split, index within that split) of source item ``index``."""
        if not 0 <= index < len(self):
            raise IndexError(f"parametric source has {len(self)} items, asked for {index}")
        split = [name for name, start in self._starts().items() if index >= start][-1]
        return split, index - self._starts()[split]

    def params(self, index: int) -> tuple[str, dict]:
        """(family, parameter vector) of source item ``index``."""
        from sato_jax.data.parametric import mesh_params

        split, local = self.locate(index)
        return mesh_params(
            local, split=split, seed=self.cfg.seed, families=self.cfg.families, strata=self.cfg.strata
        )

    def name(self, index: int) -> str:
        split, local = self.locate(index)
        return f"parametric:{self.params(index)[0]}:{split}:{self.cfg.seed}:{local}"

    def load(self, index: int) -> Mesh:
        from sato_jax.data.parametric import build

        return build(*self.params(index), quad=self.cfg.quad)


def list_mesh_files(path: str, extensions: Sequence[str] = MESH_SUFFIXES) -> list[str]:
    """Mesh files under ``path`` (recursive), sorted by relative path; ``path`` may be one file."""
    if os.path.isfile(path):
        return [path]
    if not os.path.isdir(path):
        raise FileNotFoundError(f"{path!r}: no such mesh directory")
    found = []
    for root, dirs, files in os.walk(path):
        dirs.sort()  # deterministic walk
        found.extend(os.path.join(root, f) for f in files if f.lower().endswith(tuple(extensions)))
    return sorted(found, key=lambda p: os.path.relpath(p, path))


class DirectorySource:
    """Mesh files of a folder (OBJ / GLB / GLTF / PLY / STL / OFF), read with the project's loader."""

    def __init__(self, path: str, files: Sequence[str] | None = None):
        self.path = path
        self.files = list(files) if files is not None else list_mesh_files(path)
        if not self.files:
            shards = os.path.isdir(path) and any(f.endswith(".array_record") for f in os.listdir(path))
            hint = ": it holds ArrayRecord shards, use data.source=arrayrecord" if shards else ""
            raise FileNotFoundError(f"data.path {path!r}: no mesh files ({', '.join(MESH_SUFFIXES)}){hint}")

    def __len__(self) -> int:
        return len(self.files)

    def name(self, index: int) -> str:
        return self.files[index]

    def load(self, index: int) -> Mesh:
        return load_mesh(self.files[index])


class ArrayRecordSource:
    """Preprocessed shards (see ``sato_jax.data.preprocess``): one normalized mesh per record."""

    def __init__(self, path: str):
        self.path = path
        self.shards = list_shards(path)
        self._reader = read_records(self.shards)
        self._len = len(self._reader)

    def __len__(self) -> int:
        return self._len

    def _records(self):
        if self._reader is None:  # opened lazily so the object pickles cheaply into workers
            self._reader = read_records(self.shards)
        return self._reader

    def __getstate__(self):
        return {"path": self.path, "shards": self.shards, "_len": self._len, "_reader": None}

    def name(self, index: int) -> str:
        return f"{self.path}#{index}"

    def load(self, index: int) -> Mesh:
        return record_to_mesh(self._records()[index])[0]


def make_source(cfg: DataConfig):
    """The source named by ``cfg.source``; DataError when data.path has no data to give."""
    if cfg.source == "procedural":
        p = cfg.procedural
        return ProceduralSource(p.num_meshes, seed=p.seed, families=p.families, quad=p.quad)
    if cfg.source == "parametric":
        return ParametricSource(cfg.parametric)
    if cfg.source == "directory":
        if not os.path.exists(cfg.path):
            raise DataError(f"data.path {cfg.path!r}: no such mesh file or directory")
        try:
            return DirectorySource(cfg.path)
        except FileNotFoundError as err:
            raise DataError(str(err)) from None
    if cfg.source == "arrayrecord":
        try:
            return ArrayRecordSource(cfg.path)
        except FileNotFoundError as err:
            raise DataError(str(err)) from None
        except Exception as err:  # noqa: BLE001 - array_record raises several types for a bad shard
            raise DataError(
                f"data.path {cfg.path!r}: cannot read the ArrayRecord shards ({type(err).__name__}: "
                f"{' '.join(str(err).split())[:200]})"
            ) from None
    raise ValueError(
        f"data.source {cfg.source!r} is not one of procedural, parametric, directory, arrayrecord"
    )
