"""The programs a plan compiles, lowered from abstract shapes on a given device mesh.

* :func:`lower_train_step` — the trainer's state-donating sharded step, exactly what
  ``python -m sato_jax.train`` jits (``training.train_step.jit_train_step``);
* :func:`lower_prefill` — the sampler's first program (``Sampler._begin``): encode the points,
  every block's cross-attention K/V, the empty static cache, the prompt through every depth;
* :func:`lower_decode_steps` — the sampler's one-token step with its static KV cache
  (``CachedDecoder.decode_step``), once per phase of a super-step (phase p runs the depths that
  advance at p: a super-step of prod(k) tokens is these programs in turn).

Nothing is allocated or run: parameters and inputs are ShapeDtypeStructs carrying their shardings
(parameters by the model's logical-axis rules, batches over ``data × fsdp`` where they divide).
Everything traces under ``jax.set_mesh(mesh)``, so the model's kernel choice follows the mesh's
platform (``model.platform.compile_platform``), not the host's.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools

import jax
import jax.numpy as jnp
from jax.sharding import NamedSharding, PartitionSpec

from sato_jax.config import Config
from sato_jax.data.batch import batch_spec
from sato_jax.sampling import grammar as grammar_lib
from sato_jax.sampling.cache import make_cache_spec
from sato_jax.sampling.sampler import Sampler
from sato_jax.sampling.serving import serving_params
from sato_jax.training.device_mesh import BATCH_AXES, data_parallel_size
from sato_jax.training.loop import check_batch_layout, sato_model_parts
from sato_jax.training.optimizer import make_lr_schedule, make_optimizer
from sato_jax.training.sharding import abstract_sharded_state, batch_sharding
from sato_jax.training.train_step import jit_train_step, make_init_state


@dataclasses.dataclass(frozen=True)
class Lowered:
    """One lowered program: ``name`` ("train_step", "prefill", "decode_phase0" ...), the
    ``jax.stages.Lowered``, and the abstract train state (train step only, for the split report)."""

    name: str
    lowered: jax.stages.Lowered
    abstract_state: dict | None = None


@contextlib.contextmanager
def _on_mesh(cfg: Config, mesh):
    parts = sato_model_parts(cfg.model, mesh)
    with jax.set_mesh(mesh), parts.context():
        yield parts


def lower_train_step(cfg: Config, mesh) -> Lowered:
    """The train step of ``cfg`` at ``train.batch_size`` (global) on ``mesh``."""
    check_batch_layout(cfg, mesh)
    optimizer = make_optimizer(cfg.train)
    window, points = cfg.data.window, cfg.data.num_points
    data_sharding = batch_sharding(mesh)
    spec = batch_spec(
        cfg.train.batch_size, window, points, pack=cfg.data.pack, pack_slots=cfg.data.pack_slots
    )
    abstract_batch = {
        key: jax.ShapeDtypeStruct(array.shape, array.dtype, sharding=data_sharding)
        for key, array in spec.items()
        if not array.host_only
    }
    with _on_mesh(cfg, mesh) as parts:
        init_state_fn = make_init_state(parts.init, optimizer, window, points)
        abstract_state, shardings = abstract_sharded_state(
            init_state_fn, parts.param_shardings, optimizer, mesh, cfg.train.seed
        )
        step = jit_train_step(
            parts.apply, optimizer, make_lr_schedule(cfg.train), cfg.train.grad_accum, mesh, shardings
        )
        return Lowered("train_step", step.lower(abstract_state, abstract_batch), abstract_state)


def _rows_sharding(mesh, batch: int):
    """Arrays with ``batch`` rows first: split over data × fsdp where that divides, else replicated."""
    if batch % data_parallel_size(mesh) == 0:
        return NamedSharding(mesh, PartitionSpec(BATCH_AXES))
    return NamedSharding(mesh, PartitionSpec())


def _abstract(tree, mesh, batch: int):
    """ShapeDtypeStructs of ``tree``'s leaves; row-first leaves sharded by rows, the rest replicated."""
    rows, rep = _rows_sharding(mesh, batch), NamedSharding(mesh, PartitionSpec())

    def one(x):
        sharding = rows if x.ndim and x.shape[0] == batch else rep
        return jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding)

    return jax.tree.map(one, tree)


def _sampler_inputs(cfg: Config, mesh, parts, batch: int, max_positions: int, prompt_len: int):
    """(sampler, cache spec, abstract params, points, prompt, grammar state) of the sampler's programs."""
    sampler = Sampler(cfg.model)
    spec = make_cache_spec(cfg.model, batch, max_positions)
    init = parts.init
    tokens = jax.ShapeDtypeStruct((1, cfg.data.window), jnp.int32)
    cloud = jax.ShapeDtypeStruct((1, cfg.data.num_points, 6), jnp.float32)
    params = jax.eval_shape(init, jax.eval_shape(lambda: jax.random.PRNGKey(0)), tokens, cloud)
    shardings = parts.param_shardings(params)
    params = jax.tree.map(lambda a, s: jax.ShapeDtypeStruct(a.shape, a.dtype, sharding=s), params, shardings)
    params = serving_params(params, cfg.model)  # as the sampler runs them (unrolled, compute dtype)
    points = _abstract(jax.ShapeDtypeStruct((batch, cfg.data.num_points, 6), jnp.float32), mesh, batch)
    prompt = _abstract(jax.ShapeDtypeStruct((batch, prompt_len), jnp.int32), mesh, batch)
    grammar = _abstract(jax.eval_shape(functools.partial(grammar_lib.initial_state, batch)), mesh, batch)
    return sampler, spec, params, points, prompt, grammar


def _check_sampling_sizes(batch: int, max_positions: int, prompt_len: int) -> None:
    from sato_jax.config_schema import ConfigError

    if batch < 1 or prompt_len < 1 or max_positions < prompt_len:
        raise ConfigError(
            f"sampling programs need --batch >= 1 and 1 <= --prompt-len <= --max-positions, got "
            f"batch {batch}, prompt length {prompt_len}, max positions {max_positions}"
        )


def lower_prefill(cfg: Config, mesh, batch: int, max_positions: int, prompt_len: int = 1) -> Lowered:
    """The sampler's prefill (``Sampler._begin``) of ``batch`` rows: a cache for ``max_positions``
    tokens, a ``prompt_len``-token prompt (BOS alone by default, as ``generate`` starts)."""
    _check_sampling_sizes(batch, max_positions, prompt_len)
    with _on_mesh(cfg, mesh) as parts:
        sampler, spec, params, points, prompt, grammar = _sampler_inputs(
            cfg, mesh, parts, batch, max_positions, prompt_len
        )
        return Lowered("prefill", Sampler._begin.lower(sampler, params, points, prompt, grammar, spec=spec))


def lower_decode_steps(cfg: Config, mesh, batch: int, max_positions: int) -> list[Lowered]:
    """The one-token decode step of ``batch`` rows with a static cache for ``max_positions``
    tokens, one program per phase 0..prod(k)−1 (the cache donated, as the sampler's loop does)."""
    _check_sampling_sizes(batch, max_positions, 1)
    out = []
    with _on_mesh(cfg, mesh) as parts:
        sampler, spec, params, points, prompt, grammar = _sampler_inputs(
            cfg, mesh, parts, batch, max_positions, 1
        )
        begin = functools.partial(Sampler._begin, sampler, spec=spec)
        cache = _abstract(jax.eval_shape(begin, params, points, prompt, grammar).cache, mesh, batch)
        token = _abstract(jax.ShapeDtypeStruct((batch,), jnp.int32), mesh, batch)
        for phase in range(spec.superstep):
            step = jax.jit(
                functools.partial(sampler.decoder.decode_step, spec=spec, phase=phase), donate_argnums=(1,)
            )
            out.append(Lowered(f"decode_phase{phase}", step.lower(params, cache, token)))
    return out
