"""The sampling budget: the tokenizer's worst-case tokens per face, the sampling: config section, and
the grammar's report of when the budget winds a row up."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from sato_jax.config import ConfigError, load_config
from sato_jax.data.filters import face_count
from sato_jax.data.procedural import FAMILIES, generate
from sato_jax.sampling import grammar
from sato_jax.sampling.config import SamplingConfig, max_tokens_for, resolve_max_tokens
from sato_jax.tokenizer import encode, vocab
from sato_jax.tokenizer.stats import max_tokens_per_face


def test_worst_case_tokens_per_face_bounds_and_is_reached_by_disjoint_faces():
    rng = np.random.default_rng(0)
    faces = 200
    # Every face its own strip, vertices scattered (consecutive vertices rarely share a C1 cell):
    # the bound 9 per triangle / 12 per quad is reached up to a few shared prefixes.
    tri = encode(rng.uniform(-1, 1, (3 * faces, 3)), np.arange(3 * faces).reshape(faces, 3), mode="tri")
    assert 2 + 8.9 * faces <= len(tri) <= 2 + max_tokens_per_face("tri") * faces == 2 + 9 * faces
    quads = rng.uniform(-1, 1, (4 * faces, 3)), np.arange(4 * faces).reshape(faces, 4)
    quad = encode(*quads, mode="quad")
    assert 2 + 11.9 * faces <= len(quad) <= 2 + max_tokens_per_face("quad", "polygons") * faces
    assert len(quad) <= 2 + max_tokens_per_face("quad") * face_count(quads[1], "triangles")
    assert len(encode(*quads, mode="tri")) <= 2 + max_tokens_per_face("tri", "polygons") * faces
    for family in FAMILIES:
        mesh = generate(family, 0)
        for mode in ("tri", "quad"):
            for unit in ("triangles", "polygons"):
                bound = 2 + max_tokens_per_face(mode, unit) * face_count(mesh.faces, unit)
                assert len(encode(mesh.vertices, mesh.faces, mode=mode)) <= bound, (family, mode, unit)
    with pytest.raises(ValueError, match="count_faces_as"):
        max_tokens_per_face("tri", "edges")


def test_default_budget_covers_the_longest_mesh_the_filters_allow():
    cfg = load_config("configs/stage1_tri.yaml")  # the paper's data: up to 16K faces
    assert cfg.sampling == SamplingConfig()
    assert max_tokens_for(cfg.data) == resolve_max_tokens(cfg.sampling, cfg.data) == 1 + 9 * 16_000
    polygons = load_config("configs/stage1_tri.yaml", ["data.filters.count_faces_as=polygons"])
    assert max_tokens_for(polygons.data) == 1 + 18 * 16_000
    quad = load_config("configs/stage3_quad.yaml", ["data.filters.count_faces_as=polygons"])
    assert quad.data.mode == "quad" and max_tokens_for(quad.data) == 1 + 12 * quad.data.filters.max_faces
    explicit = load_config(
        None, ["sampling.max_tokens=5000", "sampling.temperature=0.7", "sampling.top_p=0.9"]
    )
    assert resolve_max_tokens(explicit.sampling, explicit.data) == 5000


@pytest.mark.parametrize(
    "override, match",
    [
        ("sampling.max_tokens=-1", "max_tokens"),
        ("sampling.top_p=0", "top_p"),
        ("sampling.temperature=-0.5", "temperature"),
        ("sampling.top_k=-2", "top_k"),
        ("sampling.window=3", "unknown config key 'sampling.window'"),
    ],
)
def test_bad_sampling_config_values_name_the_key(override, match):
    with pytest.raises(ConfigError, match=match):
        load_config(None, [override])


def test_budget_binds_only_when_the_budget_removes_a_choice():
    strip = [vocab.C1T_OFFSET + 5, vocab.C2_OFFSET + 7, vocab.C3_OFFSET + 9, vocab.C3_OFFSET + 10]
    _, open_strip = grammar.check_prefix(np.asarray(strip + [vocab.C3_OFFSET + 11]), uv=False)
    _, start = grammar.check_prefix(np.asarray([], np.int32).reshape(1, 0), uv=False)

    def binds(state, remaining):
        return bool(grammar.budget_binds(state, jnp.asarray([remaining], jnp.int32), uv=False)[0])

    assert not binds(open_strip, 10_000) and not binds(open_strip, 8)
    assert binds(open_strip, 1)  # only EOS left: the budget forces it
    assert binds(open_strip, 5)  # no room for a new strip (C1t C2 C3 C3 C3 EOS)
    # At the start only C1t is allowed anyway, even at the smallest budget that can finish a mesh.
    assert not binds(start, grammar.MIN_TOKENS_TO_EOS)
