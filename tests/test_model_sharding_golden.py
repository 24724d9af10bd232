"""The paper config's parameter shardings on 8 devices against the golden file (MaxText style).

A change to the rules table, a parameter's logical axes or the model's structure shows up here as a
named difference. If the change is intended, rewrite the golden file with:

    python -m sato_jax.model.summary --config configs/stage1_tri.yaml --write-sharding \\
        tests/golden/stage1_tri_sharding_8dev.json
"""

from __future__ import annotations

import json
import math
import os

import jax
import pytest

from sato_jax.config import load_config
from sato_jax.model.mesh_axes import MESH_AXES, resolve_mesh_shape
from sato_jax.model.summary import param_sharding_table

# One worker runs the whole module: its module fixture is built once (tests/conftest.py).
pytestmark = pytest.mark.xdist_group("sharding_golden")

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GOLDEN = os.path.join(ROOT, "tests", "golden", "stage1_tri_sharding_8dev.json")
REWRITE = (
    "python -m sato_jax.model.summary --config configs/stage1_tri.yaml --write-sharding "
    + os.path.relpath(GOLDEN, ROOT)
)


@pytest.fixture(scope="module")
def computed():
    """(golden file, the mesh and the sharding table the code computes for its config)."""
    with open(GOLDEN) as f:
        golden = json.load(f)
    cfg = load_config(os.path.join(ROOT, golden["config"]), golden["overrides"])
    mesh = dict(zip(MESH_AXES, resolve_mesh_shape(cfg.mesh, golden["devices"])))
    return golden, mesh, param_sharding_table(cfg.model, mesh)


def test_paper_config_shardings_match_the_golden_file(computed):
    golden, mesh, table = computed
    assert mesh == golden["mesh"] == {"data": 1, "fsdp": 8, "tensor": 1}
    missing = sorted(set(golden["params"]) - set(table))
    extra = sorted(set(table) - set(golden["params"]))
    changed = [name for name in table if name in golden["params"] and table[name] != golden["params"][name]]
    assert not (missing or extra or changed), (
        f"shardings differ from {GOLDEN}: missing {missing[:3]}, new {extra[:3]}, changed "
        f"{[(n, golden['params'][n], table[n]) for n in changed[:3]]}; if intended: {REWRITE}"
    )


def test_every_large_paper_weight_is_split_over_fsdp(computed):
    # The shardings the code computes (not the golden file): each device holds 1/8 of every
    # weight matrix of the 0.77B model, split over fsdp.
    _, mesh, table = computed
    large = {n: r for n, r in table.items() if len(r["shape"]) >= 2 and max(r["shape"]) >= 1024}
    # The decoder's and encoder's matrices, not a few; a stacked one (model.scan_layers) is one
    # matrix per layer.
    count = sum(r["shape"][0] if r["logical"][0] == "layers" else 1 for r in large.values())
    assert count > 100, sorted(table)[:5]
    for name, row in large.items():
        assert "fsdp" in json.dumps(row["spec"]), name
        assert math.prod(row["shard_shape"]) * mesh["fsdp"] == math.prod(row["shape"]), name


def test_stacked_layers_are_never_split(computed):
    # stage1_tri runs with model.scan_layers: each level's blocks and the encoder's self-attention
    # layers are stacked on a leading "layers" axis, which the rules table keeps unsharded.
    _, _, table = computed
    stacked = {n: r for n, r in table.items() if r["logical"][:1] == ["layers"]}
    assert any("level2_blocks" in n for n in stacked) and any("['encoder']['layers']" in n for n in stacked)
    assert not any("_block0" in n or "['layer0']" in n for n in table)
    for name, row in stacked.items():
        assert row["spec"][0] is None and row["shard_shape"][0] == row["shape"][0], name


def test_sharding_table_refuses_an_indivisible_dimension():
    cfg = load_config(os.path.join(ROOT, "configs", "tiny.yaml"))
    with pytest.raises(Exception, match="not divisible"):
        param_sharding_table(cfg.model, {"data": 1, "fsdp": 3, "tensor": 1})


def test_the_trainers_shardings_on_a_tpu_topologys_mesh_match_the_golden_file(computed):
    """The same file against what the trainer builds on 8 real TPU devices (v5p:2x2x2, libtpu's
    topology seen from this CPU host; ``mesh_utils`` orders them by the physical torus)."""
    from conftest import require_libtpu

    require_libtpu()
    from sato_jax.aot.topology import topology_devices
    from sato_jax.training.device_mesh import build_device_mesh
    from sato_jax.training.loop import sato_model_parts

    golden, _, _ = computed
    cfg = load_config(os.path.join(ROOT, golden["config"]), golden["overrides"])
    devices = topology_devices("v5p:2x2x2")
    mesh = build_device_mesh(cfg.mesh, devices=devices)
    assert mesh.devices.flat[0].platform == "tpu" and dict(mesh.shape) == golden["mesh"]
    shardings = sato_model_parts(cfg.model, mesh).param_shardings(None)
    got = {}
    for key, sharding in jax.tree_util.tree_flatten_with_path(shardings)[0]:
        name = jax.tree_util.keystr(key)
        shape = tuple(golden["params"][name]["shape"])
        spec = list(sharding.spec) + [None] * (len(shape) - len(sharding.spec))
        got[name] = (
            [list(e) if isinstance(e, tuple) else e for e in spec],
            list(sharding.shard_shape(shape)),
        )
    assert set(got) == set(golden["params"])
    wrong = [
        n
        for n, (spec, shard) in got.items()
        if (spec, shard) != (golden["params"][n]["spec"], golden["params"][n]["shard_shape"])
    ]
    assert not wrong, [(n, got[n], golden["params"][n]["spec"]) for n in wrong[:3]]
