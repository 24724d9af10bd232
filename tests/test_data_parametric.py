"""Parametric families: closed outward meshes, deterministic draws, a held-out split disjoint by construction."""

import numpy as np
import pytest
import trimesh

from sato_jax.config import ConfigError, load_config
from sato_jax.data import parametric
from sato_jax.data.pipeline import make_dataset
from sato_jax.data.sources import ParametricSource, make_source
from sato_jax.mesh import normalize_vertices, triangulate_faces
from sato_jax.tokenizer import encode


def _trimesh(mesh):
    return trimesh.Trimesh(mesh.vertices, triangulate_faces(mesh.faces)[0], process=False)


@pytest.mark.parametrize("family", parametric.FAMILIES)
@pytest.mark.parametrize("split", parametric.SPLITS)
def test_every_family_builds_closed_outward_meshes_that_fit_a_512_window(family, split):
    index = parametric.FAMILIES.index(family)
    for k in range(6):
        fam, params = parametric.mesh_params(index + k * len(parametric.FAMILIES), split=split, seed=3)
        assert fam == family
        mesh = parametric.build(fam, params)
        tm = _trimesh(mesh)
        assert tm.is_watertight and tm.is_winding_consistent and tm.volume > 0, (family, params)
        assert mesh.face_island is not None and len(mesh.face_island) == len(mesh.faces)
        tokens = encode(normalize_vertices(mesh.vertices), mesh.faces, mode="quad")
        assert len(tokens) < 512, (family, params, len(tokens))


def test_draws_are_a_pure_function_of_seed_split_and_index():
    a = parametric.mesh_params(7, split="heldout", seed=5)
    assert a == parametric.mesh_params(7, split="heldout", seed=5)
    assert a != parametric.mesh_params(7, split="heldout", seed=6)
    assert a != parametric.mesh_params(7, split="train", seed=5)
    m1, m2 = (
        parametric.parametric_mesh(7, split="heldout", seed=5),
        parametric.parametric_mesh(7, split="heldout", seed=5),
    )
    np.testing.assert_array_equal(m1.vertices, m2.vertices)
    np.testing.assert_array_equal(m1.faces, m2.faces)


def _draws(family: str, strata: int, seed: int, splits: tuple[str, ...]) -> dict[str, list[dict]]:
    """Parameter vectors of ``family`` per split (300 training, 100 of each other), one stream."""
    rng = np.random.default_rng(seed)
    return {
        split: [
            parametric.sample_params(family, rng, split, strata)
            for _ in range(300 if split == "train" else 100)
        ]
        for split in splits
    }


def _interpolated_values(specs, train: list[dict], other: list[dict]):
    """(spec, training values, other split's values) per continuous parameter, after checking the
    other split interpolates: inside the training values' range, never beyond it."""
    for spec in specs:
        if spec.integer:
            continue
        tv, ov = np.array([p[spec.name] for p in train]), np.array([p[spec.name] for p in other])
        assert tv.min() < ov.min() and ov.max() < tv.max(), spec.name
        yield spec, tv, ov


@pytest.mark.parametrize("strata", [2, 8])
def test_heldout_values_lie_between_training_strata_and_never_meet_a_training_value(strata):
    for family, specs in parametric.FAMILY_PARAMS.items():
        train, held = _draws(family, strata, 0, ("train", "heldout")).values()
        for p in train:
            parametric.check_split(family, p, "train", strata)
        for p in held:
            parametric.check_split(family, p, "heldout", strata)
        for spec, tv, hv in _interpolated_values(specs, train, held):
            gap = np.abs(hv[:, None] - tv[None, :]).min() / (spec.hi - spec.lo)
            assert gap >= 1 / (8 * strata) - 1e-12
        nearest = min(parametric.normalized_param_distance(family, h, t) for h in held for t in train)
        assert nearest >= 1 / (8 * strata) - 1e-12


@pytest.mark.parametrize("strata", [2, 8])
def test_validation_values_lie_in_the_outer_quarters_of_the_heldout_strata_and_meet_no_other_split(strata):
    for family, specs in parametric.FAMILY_PARAMS.items():
        train, held, val = _draws(family, strata, 1, ("train", "heldout", "validation")).values()
        for p in val:
            parametric.check_split(family, p, "validation", strata)
            for other in ("train", "heldout"):  # the rules are disjoint: no vector passes two
                with pytest.raises(ValueError, match="not a"):
                    parametric.check_split(family, p, other, strata)
        for p in held:
            with pytest.raises(ValueError, match="not a validation value"):
                parametric.check_split(family, p, "validation", strata)
        for spec, _, vv in _interpolated_values(specs, train, val):  # interpolation, like held-out
            offsets = np.array([parametric.stratum_position(spec, v, strata)[1] for v in vv])
            assert ((offsets < 0.25) | (offsets > 0.75)).all()
            assert (offsets < 0.25).any() and (offsets > 0.75).any()  # both quarters are used
            assert not np.isin(vv, [p[spec.name] for p in held]).any()


def test_check_split_names_the_parameter_that_breaks_the_rule():
    spec = parametric.FAMILY_PARAMS["box"][0]
    train_value = spec.lo + (spec.hi - spec.lo) * 0.5 / 16  # inside stratum 0 of 16
    params = {"ratio_y": train_value, "ratio_z": 0.5}
    with pytest.raises(ValueError, match=r"box\.ratio_y=.*stratum 0.*not a heldout value"):
        parametric.check_split("box", params, "heldout")
    with pytest.raises(ValueError, match="outside"):
        parametric.check_split("box", {**params, "ratio_z": 2.0}, "train")


@pytest.mark.parametrize("family", parametric.FAMILIES)
def test_every_continuous_parameter_changes_the_normalized_shape(family):
    # The pipeline normalizes scale away; a parameter that only scaled the mesh would let a
    # held-out vector normalize to a training shape (the split would be disjoint in name only).
    specs = parametric.FAMILY_PARAMS[family]
    base = {s.name: (int(s.lo) if s.integer else (s.lo + s.hi) / 2) for s in specs}
    base_vertices = normalize_vertices(parametric.build(family, base).vertices)
    for spec in (s for s in specs if not s.integer):
        step = 0.05 * (spec.hi - spec.lo)
        moved = normalize_vertices(
            parametric.build(family, {**base, spec.name: base[spec.name] + step}).vertices
        )
        assert moved.shape == base_vertices.shape
        shift = np.abs(moved - base_vertices).max()
        assert shift > 1e-3, (family, spec.name, shift)  # a pure scale moves nothing (~1e-16)


def test_unknown_family_split_or_strata_is_one_clear_error():
    with pytest.raises(ValueError, match="unknown parametric family 'blob'"):
        parametric.build("blob", {})
    with pytest.raises(ValueError, match="split must be one of"):
        parametric.mesh_params(0, split="test", seed=0)
    with pytest.raises(ValueError, match="strata must be >= 2"):
        parametric.sample_params("box", np.random.default_rng(0), "train", strata=1)


def _cfg(*extra):
    return load_config(
        None,
        overrides=[
            "data.source=parametric",
            "data.parametric.num_train=12",
            "data.parametric.num_heldout=6",
            "data.mode=quad",
            "data.window=512",
            "data.num_points=64",
            "data.batch_size=3",
            "data.filters.min_faces=1",
            "data.filters.max_faces=200",
            "data.seed=0",
            *extra,
        ],
    )


def test_parametric_source_keeps_its_own_split_train_then_heldout():
    source = make_source(_cfg().data)
    assert isinstance(source, ParametricSource) and len(source) == 18
    splits = source.splits()
    np.testing.assert_array_equal(splits["train"], np.arange(12))
    np.testing.assert_array_equal(splits["eval"], np.arange(12, 18))
    assert source.name(12).startswith("parametric:box:heldout:0:0")
    for i in splits["eval"]:
        parametric.check_split(*source.params(int(i)), "heldout")


def test_with_a_validation_split_the_source_lists_three_splits_and_evaluates_on_validation():
    source = make_source(_cfg("data.parametric.num_validation=5").data)
    assert len(source) == 23
    splits = source.splits()
    np.testing.assert_array_equal(splits["heldout"], np.arange(12, 18))
    np.testing.assert_array_equal(splits["validation"], np.arange(18, 23))
    np.testing.assert_array_equal(splits["eval"], splits["validation"])
    assert source.locate(17) == ("heldout", 5) and source.locate(18) == ("validation", 0)
    assert source.name(18).startswith("parametric:box:validation:0:0")
    for i in splits["validation"]:
        parametric.check_split(*source.params(int(i)), "validation")
    # adding validation leaves the train and held-out meshes as they were
    before = make_source(_cfg().data)
    for i in (0, 11, 12, 17):
        assert source.params(i) == before.params(i)
    with pytest.raises(IndexError, match="23 items"):
        source.locate(23)


def test_pipeline_eval_split_draws_only_heldout_meshes():
    it = make_dataset(_cfg("train.eval_every=1").data, split="eval", process_index=0, process_count=1)
    ids = np.concatenate([next(it)["example_id"] for _ in range(2)])
    assert sorted(ids.tolist()) == list(range(12, 18))
    train_it = make_dataset(_cfg().data, split="train", process_index=0, process_count=1)
    train_ids = np.concatenate([next(train_it)["example_id"] for _ in range(4)])
    assert set(train_ids.tolist()) <= set(range(12))


def test_parametric_config_rejects_a_path_an_unknown_family_and_bad_counts():
    with pytest.raises(ConfigError, match="data.path.*parametric"):
        _cfg("data.path=/tmp/x")
    with pytest.raises(ConfigError, match="unknown parametric families"):
        _cfg("data.parametric.families=[blob]")
    with pytest.raises(ConfigError, match="num_train must be >= 1"):
        _cfg("data.parametric.num_train=0")
    with pytest.raises(ConfigError, match="num_validation >= 0.*-1"):
        _cfg("data.parametric.num_validation=-1")
