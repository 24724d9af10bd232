"""Parametric mesh families with a train / held-out split that is disjoint by construction.

The generalisation benchmark (``python -m benchmarks.generalize``) trains on meshes drawn from
these families and scores generations from the point clouds of held-out meshes whose parameter
values the model never saw. Each family is a small builder over an explicit parameter vector:
continuous parameters (ratios of extents: the shape up to scale, since the pipeline normalizes
scale away) and integer ones (segment counts).

Split rule (per continuous parameter with range [lo, hi]): the range is cut into ``2K`` equal
strata. Training values are drawn uniformly inside the even strata 0, 2, …, 2K-2; held-out
values inside the central half of the interior odd strata 1, 3, …, 2K-3; validation values in
the outer quarters of those same odd strata (offset in [0, 1/4) or (3/4, 1)). So every held-out
value lies strictly between two training strata (interpolation, never past the training range)
and at least a quarter stratum, ``(hi - lo) / (8K)``, from any training value; a held-out
parameter vector can therefore never equal a training one. Validation values interpolate too
and never equal a training or a held-out value (their offsets are disjoint), but they may lie
arbitrarily close to either: validation is for choices (sampling, checkpoint, recipe), held-out
for the one final score. Integer parameters share one range
in both splits (a held-out mesh may have a segment count seen in training, never its sizes).
:func:`check_split` verifies the rule on drawn parameters.

Meshes are small (6-60 faces, 20-400 tokens in quad mode) so that a model learns them on a CPU.
Deterministic: ``parametric_mesh(index, split=..., seed=...)`` is a pure function.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence

import numpy as np

from sato_jax.data.primitives import (
    Piece,
    box_sides,
    mesh_from_pieces,
    prism,
    ring_points,
    staircase,
    torus_grid,
    triangle_fan,
    tube,
)
from sato_jax.mesh import Mesh

SPLITS = ("train", "heldout", "validation")
DEFAULT_STRATA = 8  # K: 2K strata per continuous parameter


@dataclasses.dataclass(frozen=True)
class ParamSpec:
    """One parameter: inclusive range [lo, hi]; ``integer`` draws from lo..hi in both splits."""

    name: str
    lo: float
    hi: float
    integer: bool = False


# Every family is parametrised by its shape up to scale: the pipeline normalizes each mesh (bounding
# box centred, longest side 1), so a parameter that only scaled the shape would be invisible to the
# model and to retrieval alike, and a held-out vector could normalize to a training shape. One
# extent of each family is fixed (box x side 1; outline, tube and torus radii 0.5; stair profile
# 1 x 1) and the others are ratios to it, each at most 1 where it could otherwise become the
# longest side, so distinct parameter vectors give distinct normalized shapes.
_UNIT_RADIUS = 0.5


def _box(p: Mapping[str, float]) -> list[Piece]:
    halves = np.array([1.0, p["ratio_y"], p["ratio_z"]]) / 2
    return box_sides([np.array([-h, h]) for h in halves], halves, 0)


def _prism_family(p: Mapping[str, float]) -> list[Piece]:
    outline = ring_points(np.full(int(p["sides"]), _UNIT_RADIUS), 0.0)[:, :2]
    return prism(outline, p["height"], 1, 0, 0)


def _pyramid(p: Mapping[str, float]) -> list[Piece]:
    ring = ring_points(np.full(int(p["sides"]), _UNIT_RADIUS), 0.0)
    return [
        (*triangle_fan(ring, np.array([0.0, 0.0, p["height"]]), upward=True), 0),
        (*triangle_fan(ring, np.zeros(3), upward=False), 1),
    ]


def _tube(p: Mapping[str, float]) -> list[Piece]:
    return tube(int(p["sides"]), _UNIT_RADIUS, _UNIT_RADIUS * p["inner_ratio"], p["height"], 1, 1)


def _stairs(p: Mapping[str, float]) -> list[Piece]:
    # The 1 x 1 profile with its rise scaled.
    scale = np.array([1.0, 1.0, p["rise"]])
    return [(v * scale, f, label) for v, f, label in staircase(int(p["steps"]), 1, p["depth"], 1)]


def _torus(p: Mapping[str, float]) -> list[Piece]:
    n_major, n_minor = int(p["major_segments"]), int(p["minor_segments"])
    return [(*torus_grid(n_major, n_minor, _UNIT_RADIUS, _UNIT_RADIUS * p["minor_ratio"]), 0)]


_SIDES = ParamSpec("sides", 5, 10, integer=True)
FAMILY_PARAMS: dict[str, tuple[ParamSpec, ...]] = {
    "box": (ParamSpec("ratio_y", 0.3, 1.0), ParamSpec("ratio_z", 0.3, 1.0)),  # sides y/x, z/x
    "prism": (_SIDES, ParamSpec("height", 0.2, 1.0)),  # outline radius 0.5
    "pyramid": (ParamSpec("sides", 4, 10, integer=True), ParamSpec("height", 0.3, 1.0)),
    "tube": (
        ParamSpec("sides", 6, 12, integer=True),
        ParamSpec("inner_ratio", 0.4, 0.8),
        ParamSpec("height", 0.1, 0.8),  # outer radius 0.5
    ),
    "stairs": (  # profile 1 x 1 (run x rise before scaling)
        ParamSpec("steps", 2, 5, integer=True),
        ParamSpec("depth", 0.3, 1.0),
        ParamSpec("rise", 0.4, 1.0),
    ),
    "torus": (
        ParamSpec("major_segments", 6, 10, integer=True),
        ParamSpec("minor_segments", 4, 6, integer=True),
        ParamSpec("minor_ratio", 0.2, 0.5),  # major radius 0.5
    ),
}
_BUILDERS: dict[str, Callable[[Mapping[str, float]], list[Piece]]] = {
    "box": _box,
    "prism": _prism_family,
    "pyramid": _pyramid,
    "tube": _tube,
    "stairs": _stairs,
    "torus": _torus,
}
FAMILIES: tuple[str, ...] = tuple(FAMILY_PARAMS)


def _check_split(split: str) -> None:
    if split not in SPLITS:
        raise ValueError(f"split must be one of {SPLITS}, got {split!r}")


def sample_params(family: str, rng: np.random.Generator, split: str, strata: int = DEFAULT_STRATA) -> dict:
    """One parameter vector of ``family`` for ``split`` (module docstring): {name: float | int}."""
    _check_split(split)
    if family not in FAMILY_PARAMS:
        raise ValueError(f"unknown parametric family {family!r}; known: {', '.join(FAMILIES)}")
    if strata < 2:
        raise ValueError(
            f"strata must be >= 2 (a held-out stratum needs training strata on both sides), got {strata}"
        )
    params = {}
    for spec in FAMILY_PARAMS[family]:
        if spec.integer:
            params[spec.name] = int(rng.integers(int(spec.lo), int(spec.hi) + 1))
            continue
        if split == "train":
            stratum, offset = 2 * int(rng.integers(0, strata)), rng.uniform(0.0, 1.0)
        elif split == "heldout":
            stratum, offset = 2 * int(rng.integers(0, strata - 1)) + 1, rng.uniform(0.25, 0.75)
        else:  # validation: the outer quarters [0, 1/4) and (3/4, 1) of the same odd strata
            stratum, u = 2 * int(rng.integers(0, strata - 1)) + 1, rng.uniform(0.0, 0.5)
            offset = u if u < 0.25 else u + 0.5  # (exactly 0.75 has probability ~0; check_split rejects it)
        params[spec.name] = float(spec.lo + (spec.hi - spec.lo) * (stratum + offset) / (2 * strata))
    return params


def stratum_position(spec: ParamSpec, value: float, strata: int = DEFAULT_STRATA) -> tuple[int, float]:
    """(stratum index, offset in [0, 1) inside it) of a continuous value."""
    t = (value - spec.lo) / (spec.hi - spec.lo) * (2 * strata)
    stratum = int(np.clip(np.floor(t), 0, 2 * strata - 1))
    return stratum, float(t - stratum)


def check_split(family: str, params: Mapping[str, float], split: str, strata: int = DEFAULT_STRATA) -> None:
    """Raise ValueError unless every continuous value of ``params`` obeys ``split``'s strata rule."""
    _check_split(split)
    for spec in FAMILY_PARAMS[family]:
        value = params[spec.name]
        if not spec.lo <= value <= spec.hi:
            raise ValueError(f"{family}.{spec.name}={value} is outside [{spec.lo}, {spec.hi}]")
        if spec.integer:
            continue
        stratum, offset = stratum_position(spec, value, strata)
        interior_odd = stratum % 2 == 1 and stratum < 2 * strata - 1
        if split == "train":
            ok = stratum % 2 == 0
        elif split == "heldout":
            ok = interior_odd and 0.25 <= offset <= 0.75
        else:
            ok = interior_odd and (offset < 0.25 or offset > 0.75)
        if not ok:
            raise ValueError(
                f"{family}.{spec.name}={value:.6f} lies in stratum {stratum} (offset {offset:.3f}): "
                f"not a {split} value"
            )


def normalized_param_distance(family: str, a: Mapping[str, float], b: Mapping[str, float]) -> float:
    """Max over continuous parameters of |a - b| / (hi - lo): 0 only for equal sizes."""
    return max(abs(a[s.name] - b[s.name]) / (s.hi - s.lo) for s in FAMILY_PARAMS[family] if not s.integer)


def family_of(index: int, families: Sequence[str] = ()) -> str:
    names = tuple(families) or FAMILIES
    return names[index % len(names)]


def mesh_params(
    index: int, *, split: str, seed: int, families: Sequence[str] = (), strata: int = DEFAULT_STRATA
):
    """(family, params) of mesh ``index`` of ``split``: family ``families[index % len]``."""
    _check_split(split)
    family = family_of(index, families)
    rng = np.random.default_rng([int(seed), SPLITS.index(split), int(index), FAMILIES.index(family)])
    return family, sample_params(family, rng, split, strata)


def build(family: str, params: Mapping[str, float], *, quad: bool = True) -> Mesh:
    """The mesh of one parameter vector: vertices (N, 3) float64 z-up, faces (F, 4) int64, islands."""
    if family not in _BUILDERS:
        raise ValueError(f"unknown parametric family {family!r}; known: {', '.join(FAMILIES)}")
    return mesh_from_pieces(_BUILDERS[family](params), quad=quad)


def parametric_mesh(
    index: int,
    *,
    split: str,
    seed: int,
    families: Sequence[str] = (),
    strata: int = DEFAULT_STRATA,
    quad: bool = True,
) -> Mesh:
    family, params = mesh_params(index, split=split, seed=seed, families=families, strata=strata)
    return build(family, params, quad=quad)
