"""The paper config's parameter shardings on 8 devices against the golden file (MaxText style).

A change to the rules table, a parameter's logical axes or the model's structure shows up here as a
named difference. If the change is intended, rewrite the golden file with:

    python -m sato_jax.model.summary --config configs/stage1_tri.yaml --write-sharding \\
        tests/golden/stage1_tri_sharding_8dev.json
"""

from __future__ import annotations

import json
import os

import pytest

from sato_jax.config import load_config
from sato_jax.model.mesh_axes import MESH_AXES, resolve_mesh_shape
from sato_jax.model.summary import param_sharding_table

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
GOLDEN = os.path.join(ROOT, "tests", "golden", "stage1_tri_sharding_8dev.json")
REWRITE = (
    "python -m sato_jax.model.summary --config configs/stage1_tri.yaml --write-sharding "
    + os.path.relpath(GOLDEN, ROOT)
)


def test_paper_config_shardings_match_the_golden_file():
    with open(GOLDEN) as f:
        golden = json.load(f)
    cfg = load_config(os.path.join(ROOT, golden["config"]), golden["overrides"])
    mesh = dict(zip(MESH_AXES, resolve_mesh_shape(cfg.mesh, golden["devices"])))
    assert mesh == golden["mesh"] == {"data": 1, "fsdp": 8, "tensor": 1}
    table = param_sharding_table(cfg.model, mesh)
    missing = sorted(set(golden["params"]) - set(table))
    extra = sorted(set(table) - set(golden["params"]))
    changed = [name for name in table if name in golden["params"] and table[name] != golden["params"][name]]
    assert not (missing or extra or changed), (
        f"shardings differ from {GOLDEN}: missing {missing[:3]}, new {extra[:3]}, changed "
        f"{[(n, golden['params'][n], table[n]) for n in changed[:3]]}; if intended: {REWRITE}"
    )


def test_every_large_paper_weight_is_split_over_fsdp():
    with open(GOLDEN) as f:
        golden = json.load(f)
    for name, row in golden["params"].items():
        if len(row["shape"]) >= 2 and max(row["shape"]) >= 1024:  # every weight matrix of the 0.77B model
            assert "fsdp" in json.dumps(row["spec"]), name


def test_sharding_table_refuses_an_indivisible_dimension():
    cfg = load_config(os.path.join(ROOT, "configs", "tiny.yaml"))
    with pytest.raises(Exception, match="not divisible"):
        param_sharding_table(cfg.model, {"data": 1, "fsdp": 3, "tensor": 1})
