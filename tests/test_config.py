"""The typed config (sato_jax.config): strict keys, training sections, and the stage configs."""

from __future__ import annotations

import pathlib

import pytest

from sato_jax.config import ConfigError, dump_config, load_config

STAGES = ("stage1_tri", "stage2_uv", "stage3_quad")


def test_tiny_config_is_the_cpu_main_job():
    cfg = load_config("configs/tiny.yaml")
    assert cfg.data.source == "procedural"  # runs with no download
    assert cfg.train.steps > 0 and cfg.checkpoint.every > 0 and cfg.mesh.data == -1


@pytest.mark.parametrize("name", STAGES)
def test_stage_configs_are_paper_scale(name):
    cfg = load_config(f"configs/{name}.yaml")
    assert cfg.name == name
    assert cfg.data.window == cfg.model.window == 9216 and cfg.data.num_points == 81920
    assert cfg.model.levels == [4, 4, 5, 4, 4] and cfg.model.shortening == [3, 3] and cfg.model.width == 1024
    assert (
        cfg.model.compute_dtype == "bfloat16"
        and cfg.model.param_dtype == "float32"
        and cfg.model.remat == "full"
    )
    assert cfg.train.batch_size % (8 * cfg.train.grad_accum) == 0 and cfg.mesh.fsdp == 8


def test_stage_schedules_follow_the_paper():
    s1, s2, s3 = (load_config(f"configs/{name}.yaml") for name in STAGES)
    for cfg in (s1, s2):
        assert (cfg.train.schedule, cfg.train.lr, cfg.train.min_lr) == ("cosine", 1e-4, 1e-5)
    assert (s3.train.schedule, s3.train.lr) == ("constant", 1e-5)
    assert (s1.data.mode, s1.data.uv, s2.data.mode, s2.data.uv, s3.data.mode, s3.data.uv) == (
        "tri", False, "tri", True, "quad", True,
    )  # fmt: skip
    assert s1.train.init_from is None and s2.train.init_from and s3.train.init_from
    assert (s1.train.steps, s2.train.steps, s3.train.steps) == (200_000, 80_000, 25_000)


def test_resolved_config_round_trips_through_yaml(tmp_path):
    cfg = load_config("configs/stage2_uv.yaml", ["train.steps=7", "mesh.tensor=2", "mesh.fsdp=4"])
    dump_config(cfg, str(tmp_path / "config.yaml"))
    assert load_config(str(tmp_path / "config.yaml")) == cfg


@pytest.mark.parametrize(
    "overrides, message",
    [
        (["train.stepz=3"], "unknown config key 'train.stepz'"),
        (["trian.steps=3"], "unknown config key 'trian'"),
        (["checkpoint.keep=0"], "checkpoint.keep >= 1"),
        (["checkpoint.every=two"], "checkpoint.every: expected an integer"),
        (["mesh.tensor=0"], "mesh axis sizes must be positive or -1"),
        (["train.lr=fast"], "train.lr: expected a number"),
        (["train.min_lr=1e-2"], "train.min_lr <= train.lr"),
        (["train.schedule=linear"], "train.schedule: 'linear' is not one of"),
        (["train.log_every=0"], "train.log_every >= 1"),
        (["train.batch_size=6", "train.grad_accum=4"], "not divisible by train.grad_accum=4"),
    ],
)
def test_bad_training_keys_raise_one_error_naming_the_key(overrides, message):
    with pytest.raises(ConfigError, match=None) as err:
        load_config("configs/tiny.yaml", overrides)
    assert message in str(err.value)


def test_yaml_exponent_floats_are_numbers():
    assert load_config(None, ["train.lr=1e-4", "train.min_lr=1E-6"]).train.lr == 1e-4


@pytest.mark.parametrize("name", STAGES)
def test_v5e_stage_configs_are_their_stage_on_a_v5e16_mesh_with_one_window_per_chip_per_micro_batch(name):
    import dataclasses

    from sato_jax.model.mesh_axes import resolve_mesh_shape

    base, v5e = load_config(f"configs/{name}.yaml"), load_config(f"configs/{name}_v5e.yaml")
    # The same model: only how the backward pass keeps activations and how many heads' point K/V
    # are held at a time differ (neither changes the parameters or the outputs).
    assert (v5e.model.remat, v5e.model.encoder.cross_head_groups) == ("narrow_dots_saveable", 1)
    same = dataclasses.replace(
        v5e.model,
        remat=base.model.remat,
        encoder=dataclasses.replace(
            v5e.model.encoder, cross_head_groups=base.model.encoder.cross_head_groups
        ),
    )
    assert v5e.name == f"{name}_v5e" and same == base.model and v5e.model.scan_layers
    assert (
        v5e.data == base.data and v5e.train.schedule == base.train.schedule and v5e.train.lr == base.train.lr
    )
    assert v5e.train.batch_size // v5e.train.grad_accum == 16  # one window per chip on 16 chips
    assert v5e.train.batch_size >= 64  # the paper-sized global batch (stage II: 256)
    assert resolve_mesh_shape(v5e.mesh, 16) == (2, 8, 1)
    assert (v5e.train.init_from is None) == (name == "stage1_tri")
    if v5e.train.init_from:
        assert v5e.train.init_from.endswith("_v5e")  # the chain stays on the v5e runs


@pytest.mark.parametrize("name", STAGES)
def test_gpu_stage_configs_are_their_stage_without_remat_one_window_per_gpu_on_the_papers_gpu_count(name):
    import dataclasses

    base, gpu = load_config(f"configs/{name}.yaml"), load_config(f"configs/{name}_gpu.yaml")
    assert gpu.name == f"{name}_gpu" and gpu.model.remat == "none"
    assert dataclasses.replace(gpu.model, remat=base.model.remat) == base.model  # the same model
    assert gpu.data == base.data and gpu.train.lr == base.train.lr and gpu.train.steps == base.train.steps
    assert gpu.train.batch_size == base.train.batch_size and gpu.train.grad_accum == 1
    papers_gpus = 256 if name == "stage2_uv" else 64  # paper Sec. 5: 64, 256 and 64 A800s
    assert gpu.train.batch_size == papers_gpus  # one window per GPU on the paper's hardware
    assert (gpu.mesh.data, gpu.mesh.fsdp) == (-1, 8)  # FSDP within a host of 8, data across hosts
    assert (gpu.train.init_from is None) == (name == "stage1_tri")
    if gpu.train.init_from:
        assert gpu.train.init_from.endswith("_gpu")  # the chain stays on the GPU runs


def test_data_and_model_window_are_one_setting_an_override_of_either_sets_both(tmp_path):
    # The sampler's per-depth windows follow model.window: a run trained on 4,096-token windows with
    # model.window left at 9,216 would sample attending twice as far back as it ever trained.
    cfg = load_config("configs/stage1_tri.yaml", ["data.window=4096"])
    assert cfg.data.window == cfg.model.window == 4096
    cfg = load_config(None, ["model.window=16", "model.window=24"])  # the last one, as for any key
    assert cfg.data.window == cfg.model.window == 24
    with pytest.raises(ConfigError, match=r"data.window \(16\) and model.window \(32\) differ"):
        load_config("configs/tiny.yaml", ["data.window=16", "model.window=32"])
    mixed = tmp_path / "mixed.yaml"
    tiny = pathlib.Path("configs/tiny.yaml").resolve()
    mixed.write_text(f"base: {tiny}\ndata:\n  window: 128\nmodel:\n  window: 256\n")
    with pytest.raises(ConfigError, match=f"{mixed}: data.window .* set model.window to 128"):
        load_config(str(mixed))
    # A file of the base: chain that sets one of them alone sets both, as an override does.
    child = tmp_path / "child.yaml"
    child.write_text(f"base: {tiny}\ndata:\n  window: 128\n")
    assert load_config(str(child)).model.window == 128
