"""Sharded training on 8 forced CPU devices equals the 1-device computation (SPEC §5).

The checks run in one subprocess (``python tests/test_sharding.py --worker``) because the device
count must be forced before JAX is imported; the worker prints one JSON object per check.
The sharded step is the real jitted train step; a gradient-capturing "optimizer" stores the
step's gradients in the optimizer state so they can be compared. Tolerance: loss within 1e-5
relative, gradients within atol 1e-5 + rtol 1e-4 (float32; sharded reductions sum in a
different order, so bits may differ).
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import numpy as np
import pytest

# One worker runs the whole module: its module fixture is built once (tests/conftest.py).
pytestmark = pytest.mark.xdist_group("sharding")

MESHES = {"1dev": (1, 1, 1), "2x2x2": (2, 2, 2), "data8": (8, 1, 1)}
MODEL_OVERRIDES = [
    "model.width=32",
    "model.heads=4",
    "model.encoder.width=32",
    "model.encoder.num_latents=8",
    "model.encoder.num_layers=0",
    "data.window=36",
    "data.num_points=32",
    "train.batch_size=8",
]


def _grad_capture():
    """An "optimizer" whose state after an update is exactly the gradient it was given (params unchanged).

    Running the real jitted train step with it exposes the sharded step's loss and gradients
    with one compile per mesh.
    """
    import jax
    import jax.numpy as jnp
    import optax

    def init(params):
        return {"grads": jax.tree.map(jnp.zeros_like, params)}

    def update(grads, state, params=None):
        return jax.tree.map(jnp.zeros_like, grads), {"grads": grads}

    return optax.GradientTransformation(init, update)


def _worker() -> None:
    import jax

    from sato_jax.config import load_config
    from sato_jax.model import param_logical_axes, partitioning
    from sato_jax.training.loop import sato_model_parts
    from sato_jax.training.optimizer import make_lr_schedule, make_optimizer
    from sato_jax.training.sharding import batch_sharding, init_sharded_state, replicated, state_shardings
    from sato_jax.training.train_step import make_init_state, make_train_step

    assert jax.device_count() == 8, jax.devices()
    cfg = load_config("configs/tiny.yaml", MODEL_OVERRIDES)
    rng = np.random.default_rng(0)
    b, w, p = cfg.train.batch_size, cfg.data.window, cfg.data.num_points
    tokens = rng.integers(0, 4800, (b, w + 1)).astype(np.int32)
    mask = np.ones((b, w), np.int32)
    mask[0, w // 2 :] = 0  # some masked targets
    host_batch = {
        "inputs": tokens[:, :-1],
        "targets": tokens[:, 1:],
        "loss_mask": mask,
        "points": rng.normal(size=(b, p, 6)).astype(np.float32),
    }
    capture = _grad_capture()
    results = {}
    for name, (d, f, t) in MESHES.items():
        t0 = time.perf_counter()
        n = d * f * t
        mesh = jax.sharding.Mesh(np.asarray(jax.devices()[:n]).reshape(d, f, t), ("data", "fsdp", "tensor"))
        parts = sato_model_parts(cfg.model, mesh)
        with jax.set_mesh(mesh):
            init_fn = make_init_state(parts.init, capture, w, p)
            state, shardings, _ = init_sharded_state(init_fn, parts.param_shardings, capture, mesh, seed=0)
            init_params = jax.device_get(state["params"])
            wanted = partitioning.logical_sharding(param_logical_axes(cfg.model), mesh)
            specs_ok, split_axes = True, set()
            for leaf, want in zip(jax.tree.leaves(state["params"]), jax.tree.leaves(wanted)):
                specs_ok &= leaf.sharding.is_equivalent_to(want, leaf.ndim)
                shard_shape = leaf.addressable_shards[0].data.shape
                for axis, entry in enumerate(leaf.sharding.spec):
                    names = (entry,) if isinstance(entry, str) else tuple(entry or ())
                    ways = int(np.prod([mesh.shape[a] for a in names]))
                    if names and ways > 1 and shard_shape[axis] * ways == leaf.shape[axis]:
                        split_axes.update(names)
            # AdamW's moments must take their params' shardings (abstract: no compile needed).
            adamw = make_optimizer(cfg.train)
            abstract = jax.eval_shape(make_init_state(parts.init, adamw, w, p), jax.random.PRNGKey(0))
            adam_sh = state_shardings(abstract, wanted, adamw, mesh)["opt_state"]
            mu = [x for x in jax.tree.leaves(adam_sh) if not x.is_fully_replicated]
            data_sh = batch_sharding(mesh)
            batch = {k: jax.device_put(v, data_sh) for k, v in host_batch.items()}
            step = jax.jit(
                make_train_step(parts.apply, capture, make_lr_schedule(cfg.train), 1, mesh),
                in_shardings=(shardings, data_sh),
                out_shardings=(shardings, replicated(mesh)),
                donate_argnums=(0,),
            )
            new_state, metrics = step(state, batch)
            grads = new_state["opt_state"]["grads"]
            grads_sharded_like_params = all(
                g.sharding.is_equivalent_to(q.sharding, g.ndim)
                for g, q in zip(jax.tree.leaves(grads), jax.tree.leaves(new_state["params"]))
            )
        print(f"{name}: {time.perf_counter() - t0:.1f} s", file=sys.stderr)
        results[name] = {
            "loss": float(metrics["loss"]),
            "grads": [np.asarray(g) for g in jax.tree.leaves(jax.device_get(grads))],
            "init": [np.asarray(x) for x in jax.tree.leaves(init_params)],
            "specs_ok": bool(specs_ok and grads_sharded_like_params),
            "split_axes": sorted(split_axes),
            "adam_moments_sharded": len(mu) > 0,
        }
    # Paper scale (stage I, mesh fsdp=8): the planned state shardings, from eval_shape only.
    stage1 = load_config("configs/stage1_tri.yaml", ["mesh.data=1", "mesh.fsdp=8"])
    mesh = jax.sharding.Mesh(np.asarray(jax.devices()).reshape(1, 8, 1), ("data", "fsdp", "tensor"))
    parts = sato_model_parts(stage1.model, mesh)
    adamw = make_optimizer(stage1.train)
    with jax.set_mesh(mesh):
        init_fn = make_init_state(parts.init, adamw, stage1.data.window, stage1.data.num_points)
        abstract = jax.eval_shape(init_fn, jax.random.PRNGKey(0))
        plan = state_shardings(abstract, parts.param_shardings(abstract["params"]), adamw, mesh)
    leaves = list(zip(jax.tree.leaves(abstract), jax.tree.leaves(plan)))
    total = sum(a.size * a.dtype.itemsize for a, _ in leaves)
    per_device = sum(int(np.prod(s.shard_shape(a.shape))) * a.dtype.itemsize for a, s in leaves)
    print(
        json.dumps({"mesh": "paper_fsdp8", "state_bytes": total, "per_device_bytes": per_device}), flush=True
    )

    ref = results["1dev"]
    for name, res in results.items():
        grad_err = max(
            float(np.max(np.abs(g - r) / (1e-5 + 1e-4 * np.abs(r))))
            for g, r in zip(res["grads"], ref["grads"])
        )
        print(
            json.dumps(
                {
                    "mesh": name,
                    "loss": res["loss"],
                    "ref_loss": ref["loss"],
                    "grad_err": grad_err,  # <= 1 means within atol 1e-5 + rtol 1e-4 everywhere
                    "max_abs_grad": max(float(np.max(np.abs(r))) for r in ref["grads"]),
                    "init_equal": all(np.array_equal(a, b) for a, b in zip(res["init"], ref["init"])),
                    "specs_ok": res["specs_ok"],
                    "split_axes": res["split_axes"],
                    "adam_moments_sharded": res["adam_moments_sharded"],
                }
            ),
            flush=True,
        )


@pytest.fixture(scope="module")
def sharded_results() -> dict:
    env = {
        **os.environ,
        # Keep the test run's XLA flags (conftest's -O0: compile time is most of this worker).
        "XLA_FLAGS": " ".join([os.environ.get("XLA_FLAGS", ""), "--xla_force_host_platform_device_count=8"]),
        "JAX_PLATFORMS": "cpu",
    }
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = os.pathsep.join([root, os.environ.get("PYTHONPATH", "")])
    proc = subprocess.run(
        [sys.executable, os.path.abspath(__file__), "--worker"],
        cwd=root,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    rows = [json.loads(line) for line in proc.stdout.splitlines() if line.startswith("{")]
    return {row["mesh"]: row for row in rows}


@pytest.mark.slow
def test_paper_scale_train_state_is_planned_fully_sharded_over_fsdp(sharded_results):
    row = sharded_results["paper_fsdp8"]
    assert row["state_bytes"] > 8e9  # ~0.77B params + AdamW moments in float32
    assert row["per_device_bytes"] < 1.05 * row["state_bytes"] / 8, row


@pytest.mark.slow
@pytest.mark.parametrize("mesh_name", ["2x2x2", "data8"])
def test_sharded_loss_and_grads_equal_one_device(sharded_results, mesh_name):
    row = sharded_results[mesh_name]
    assert row["init_equal"], "sharded init must give the same parameters as 1-device init"
    assert abs(row["loss"] - row["ref_loss"]) <= 1e-5 * abs(row["ref_loss"])
    assert row["max_abs_grad"] > 1e-3, "gradients too small for the comparison to mean anything"
    assert row["grad_err"] <= 1.0, (
        f"gradients differ beyond atol 1e-5 + rtol 1e-4 (err ratio {row['grad_err']})"
    )


@pytest.mark.slow
def test_params_and_adam_moments_are_sharded_as_the_rules_say(sharded_results):
    for row in (sharded_results[name] for name in MESHES):
        assert row["specs_ok"], f"{row['mesh']}: a param's .sharding differs from the logical-axis rules"
    mixed = sharded_results["2x2x2"]
    assert {"fsdp", "tensor"} <= set(mixed["split_axes"]), mixed["split_axes"]
    assert mixed["adam_moments_sharded"], "Adam moments must follow their params' sharding"
    assert sharded_results["data8"]["split_axes"] == [], "data=8 replicates the params"


if __name__ == "__main__" and "--worker" in sys.argv:
    _worker()
