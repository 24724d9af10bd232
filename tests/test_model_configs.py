"""Config-level model tests: parameter budgets of the shipped configs, the summary CLI, encoder modes."""

from __future__ import annotations

import json
import pathlib

import jax
import numpy as np
import pytest

import sato_jax.model as model_lib
from sato_jax.config import ConfigError, load_config
from sato_jax.model import summary
from sato_jax.model.testing import quick_params
from sato_jax.tokenizer import vocab

CONFIGS = pathlib.Path(__file__).resolve().parents[1] / "configs"


def test_paper_config_counts_are_within_20_percent_of_the_paper(capsys):
    assert summary.main(["--config", str(CONFIGS / "sato_0p5b.yaml"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert abs(out["decoder_params"] / 0.5e9 - 1) <= 0.2, out["decoder_params"]
    assert abs(out["encoder_params"] / 0.27e9 - 1) <= 0.2, out["encoder_params"]
    # The counts cover the model's whole parameter tree (nothing outside encoder / decoder), and
    # the tree holds the paper's 21 decoder blocks at width 1024: read from the built model.
    shapes = model_lib.param_shapes(load_config(str(CONFIGS / "sato_0p5b.yaml")).model)
    leaves = jax.tree_util.tree_flatten_with_path(shapes)[0]
    assert out["total_params"] == sum(int(np.prod(leaf.shape)) for _, leaf in leaves)
    # With model.scan_layers (the paper configs) a level's blocks are one stacked subtree whose
    # leading axis counts them.
    blocks = {
        path[1].key: (leaf.shape[0] if path[1].key.endswith("_blocks") else 1)
        for path, leaf in leaves
        if path[0].key == "decoder" and path[1].key.startswith("level")
    }
    assert sum(blocks.values()) == out["decoder_blocks"] == 21, blocks
    assert sorted(blocks) == [f"level{i}_blocks" for i in range(5)]
    assert shapes["decoder"]["embed"].shape[1] == 1024


def test_summary_table_lists_every_level_and_totals(capsys):
    assert summary.main(["--config", str(CONFIGS / "small.yaml")]) == 0
    text = capsys.readouterr().out
    for level in range(5):
        assert f"decoder/level{level}" in text
    assert "encoder total" in text and "decoder total" in text


def test_summary_reports_a_bad_override_as_an_error(capsys):
    assert summary.main(["--config", str(CONFIGS / "tiny.yaml"), "--set", "model.no_such_key=1"]) == 2
    assert "no_such_key" in capsys.readouterr().err


def test_summary_sharding_rejects_a_mesh_the_trainer_rejects(capsys):
    # 2 * 2 * 1 = 4 devices, not 8: the trainer's device mesh refuses it, so the summary must too.
    mesh = ["--set", "mesh.data=2", "--set", "mesh.fsdp=2", "--set", "mesh.tensor=1"]
    assert summary.main(["--config", str(CONFIGS / "tiny.yaml"), "--sharding", "--devices", "8", *mesh]) == 2
    err = capsys.readouterr().err
    assert (
        err.startswith("error: mesh: data*fsdp*tensor = 4 but there are 8 devices") and "Traceback" not in err
    )
    assert summary.main(["--config", str(CONFIGS / "tiny.yaml"), "--sharding", "--devices", "4", *mesh]) == 0


def test_summary_reads_a_full_config_but_not_its_other_sections(capsys):
    # Only model and mesh are built: a typo in the train section is tolerated, one in mesh is named.
    config = ["--config", str(CONFIGS / "stage1_tri.yaml"), "--json"]
    assert summary.main([*config, "--set", "train.stepz=1"]) == 0
    assert json.loads(capsys.readouterr().out)["width"] == 1024
    assert summary.main([*config, "--sharding", "--set", "mesh.fsdb=2"]) == 2
    assert "unknown config key 'mesh.fsdb'" in capsys.readouterr().err


def test_tiny_config_has_at_most_5m_params_and_small_sits_between():
    tiny = summary.parameter_summary(load_config(str(CONFIGS / "tiny.yaml")).model)
    small = summary.parameter_summary(load_config(str(CONFIGS / "small.yaml")).model)
    assert tiny["total_params"] <= 5_000_000
    assert tiny["total_params"] < small["total_params"] < 100_000_000


def test_config_validation_names_the_bad_model_key():
    with pytest.raises(ConfigError, match="levels"):
        load_config(None, ["model.levels=[1, 1]", "model.shortening=[3]"])
    with pytest.raises(ConfigError, match="heads"):
        load_config(None, ["model.width=30", "model.heads=4"])
    with pytest.raises(ConfigError, match="cudnn"):
        load_config(None, ["model.attention_impl=cudnn", "model.compute_dtype=float32"])
    with pytest.raises(ConfigError, match="max_input_points"):
        load_config(None, ["model.encoder.max_input_points=8", "model.encoder.num_latents=16"])
    with pytest.raises(
        ConfigError, match=r"encoder.cross_head_groups=3 must be >= 1 and divide encoder.heads=4"
    ):
        load_config(None, ["model.encoder.heads=4", "model.encoder.cross_head_groups=3"])


@pytest.mark.parametrize("sampling", ["fps", "learned"])
def test_encoder_query_modes_run_and_condition_the_logits(sampling):
    cfg = load_config(
        None,
        [
            "model.width=32",
            "model.heads=2",
            "model.encoder.width=16",  # cond width differs from the decoder width
            "model.encoder.heads=2",
            "model.encoder.num_latents=4",
            "model.encoder.num_layers=1",
            "model.encoder.max_input_points=12",
            f"model.encoder.query_sampling={sampling}",
        ],
    ).model
    fns = model_lib.build(cfg)
    params = quick_params(cfg)
    rng = np.random.default_rng(0)
    tokens = rng.integers(0, vocab.VOCAB_SIZE, (2, 4)).astype(np.int32)
    points = rng.normal(size=(2, 20, 6)).astype(np.float32)
    cond = fns.encode_points(params, points)
    assert cond.shape == (2, 4, 16)
    logits = fns.decode_tokens(params, tokens, cond)
    np.testing.assert_allclose(logits, fns.apply(params, tokens, points), atol=1e-5)
    moved = fns.apply(params, tokens, points + 0.5)
    assert np.abs(np.asarray(moved - logits)[..., : vocab.VOCAB_SIZE]).max() > 1e-4


def test_encoder_refuses_fewer_points_than_queries():
    cfg = load_config(None, ["model.encoder.num_latents=8", "model.encoder.query_sampling=fps"]).model
    fns = model_lib.build(cfg)
    with pytest.raises(ValueError, match="num_latents"):
        jax.eval_shape(fns.encode_points, model_lib.param_shapes(cfg), np.zeros((1, 4, 6), np.float32))
