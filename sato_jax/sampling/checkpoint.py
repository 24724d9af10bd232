"""Restore a trained model for inference: the workdir's resolved config + the newest params only."""

from __future__ import annotations

import os
from typing import Any

import jax
import jax.numpy as jnp

from sato_jax.config import Config, ConfigError, load_config
from sato_jax.sampling.serving import serving_params


class InferenceCheckpointError(ValueError):
    """The workdir has no usable checkpoint for inference; the message says what is wrong."""


def load_params_for_inference(workdir: str, step: int | None = None) -> tuple[Config, Any]:
    """``(cfg, params)`` from a training workdir (``sato_jax.train`` layout).

    Reads ``WORKDIR/config.yaml`` (the resolved config the trainer wrote) and restores only the
    params of the newest complete checkpoint (or of ``step``) where the run wrote them
    (``WORKDIR/checkpoints``, or the ``checkpoint.dir`` its config.yaml records), onto
    the first local device, via the training package's ``load_params``. Raises
    InferenceCheckpointError naming the workdir (or the step directory) for a missing directory,
    config or checkpoint, a config that no longer validates, params whose shapes do not match the
    config's model, or damaged checkpoint files — one line each.

    The params come back in the unrolled layout, what the cached sampler runs: a run trained with
    ``model.scan_layers: true`` (stacked blocks) is unstacked on load, and the returned config says
    ``model.scan_layers: false`` to match them (``sato_jax.model.layer_stacking``). Its matrices
    come back in ``model.compute_dtype`` (bfloat16 for the paper configs; the 1-D norm scales stay
    float32), as the sampler runs them (:func:`sato_jax.sampling.serving.serving_params`): only
    that copy is held, not the float32 one as well.
    """
    from sato_jax import model as model_lib
    from sato_jax.training import checkpointing

    workdir = os.path.abspath(workdir)
    if not os.path.isdir(workdir):
        what = "is a file, not a training workdir" if os.path.exists(workdir) else "does not exist"
        raise InferenceCheckpointError(f"checkpoint workdir {workdir} {what}")
    config_path = os.path.join(workdir, "config.yaml")
    if not os.path.isfile(config_path):
        raise InferenceCheckpointError(
            f"{workdir} has no config.yaml: not a sato_jax.train workdir (pass the directory given to --workdir)"
        )
    try:
        cfg = load_config(config_path, _trained_window_override(config_path))
    except ConfigError as err:
        said = str(err).removeprefix(f"{config_path}: ")
        raise InferenceCheckpointError(
            f"{config_path} is not a valid config for this version: {said}"
        ) from None
    root = checkpointing.workdir_checkpoint_dir(workdir)  # checkpoint.dir when the run set one
    path = str(root / str(step)) if step is not None else str(root)
    if step is not None and not (root / str(step)).is_dir():
        raise InferenceCheckpointError(f"{workdir}: no checkpoint for step {step} under {root}")
    cfg.model.scan_layers = False  # the layout returned (the sampler's), whatever the run trained
    device = jax.local_devices()[0]
    sharding = jax.sharding.SingleDeviceSharding(device)
    abstract = jax.tree.map(
        lambda s: jax.ShapeDtypeStruct(s.shape, s.dtype, sharding=sharding), model_lib.param_shapes(cfg.model)
    )
    try:
        params = checkpointing.load_params(path, abstract, cfg.model)
    except checkpointing.CheckpointNotFoundError as err:
        raise InferenceCheckpointError(f"{workdir}: no complete checkpoint ({err})") from None
    except checkpointing.CheckpointMismatchError as err:
        raise InferenceCheckpointError(
            f"{workdir}: checkpoint does not match the model of its config.yaml: {err}"
        ) from None
    except checkpointing.CheckpointUnreadableError as err:
        raise InferenceCheckpointError(str(err)) from None
    except Exception as err:  # noqa: BLE001 - Orbax raises many types for a foreign or broken tree
        raise InferenceCheckpointError(
            f"{workdir}: could not restore params ({checkpointing.short_error(err, 300)})"
        ) from None
    bad = _non_finite_leaves(params)
    if bad:  # the trainer never saves one (its NaN guard stops the run first): the bytes are damaged
        count, first = sum(n for _, n in bad), bad[0][0]
        raise InferenceCheckpointError(
            f"{path}: damaged checkpoint: {count} non-finite values in {len(bad)} parameter arrays "
            f"(first: {first})"
        )
    return cfg, serving_params(params, cfg.model)


def _trained_window_override(config_path: str) -> list[str]:
    """A run saved before data.window and model.window were one setting may hold two values (a
    ``--set data.window=…`` left model.window as it was): its model trained on ``data.window``
    windows, so that is the window to sample with — said in one warning line."""
    import sys

    from sato_jax.config_files import read_yaml

    try:
        saved = read_yaml(config_path)
        trained, sampler = saved["data"]["window"], saved["model"]["window"]
    except (ConfigError, KeyError, TypeError):
        return []  # load_config says what is wrong with the file
    if trained == sampler:
        return []
    print(
        f"warning: {config_path}: model.window {sampler} differs from data.window {trained} (a run saved "
        f"before they were one setting): sampling with the trained windows, {trained}",
        file=sys.stderr,
    )
    return [f"model.window={trained}"]


def _non_finite_leaves(params) -> list[tuple[str, int]]:
    """(path, count) of each floating leaf of ``params`` holding NaN or inf."""
    out = []
    for key_path, leaf in jax.tree_util.tree_leaves_with_path(params):
        if jnp.issubdtype(leaf.dtype, jnp.floating):
            count = int(jnp.size(leaf) - jnp.count_nonzero(jnp.isfinite(leaf)))
            if count:
                out.append((jax.tree_util.keystr(key_path), count))
    return out
