"""Orbax checkpoints of the train state and the Grain iterator state (SPEC §5).

Layout: ``WORKDIR/checkpoints/<step>/{state, data_iter}``. Orbax writes each step to a temporary
directory and renames it when complete, so a killed run leaves only complete steps behind
(``latest_step()`` skips unfinished ones).
"""

from __future__ import annotations

import json
import os
from typing import Any

import grain
import jax
import orbax.checkpoint as ocp
import yaml
from etils import epath

from sato_jax.model import layer_stacking
from sato_jax.training.config import CheckpointConfig

STATE_ITEM = "state"
DATA_ITEM = "data_iter"


class CheckpointNotFoundError(FileNotFoundError):
    """No complete checkpoint where one was asked for (``--resume`` or ``train.init_from``)."""


class IteratorStateSnapshot:
    """The iterator's state frozen at construction time.

    An async save may serialize its items after training has moved on; saving this snapshot
    (rather than the live iterator) pins the data position to the saved step. ``get_state()``
    returns bytes, which Grain's handler writes verbatim: the same JSON a ``DatasetIterator``
    would have written, so restoring into the live iterator reads it back normally.
    """

    def __init__(self, iterator: Any):
        state = iterator.get_state()
        self._state = state if isinstance(state, bytes) else json.dumps(state, indent=4).encode()

    def get_state(self) -> bytes:
        return self._state


class IteratorStateRestorer:
    """Feeds the bytes Grain's handler read back into ``iterator.set_state`` in the iterator's own format.

    Grain's handler hands raw bytes to anything that is not a Grain ``DatasetIterator`` (e.g. the
    data pipeline's batching iterator, whose state is a dict); this decodes them as the JSON that
    :class:`IteratorStateSnapshot` wrote, unless the iterator's own state is bytes.
    """

    def __init__(self, iterator: Any):
        self.iterator = iterator
        self._wants_bytes = isinstance(iterator.get_state(), bytes)

    def set_state(self, state: bytes | str | dict) -> None:
        if not self._wants_bytes and isinstance(state, (bytes, str)):
            state = json.loads(state)
        self.iterator.set_state(state)

    def start_prefetch(self) -> None:
        start = getattr(self.iterator, "start_prefetch", None)
        if start is not None:
            start()


def make_checkpoint_manager(directory: str, cfg: CheckpointConfig) -> ocp.CheckpointManager:
    """Keep-``cfg.keep``, optionally async manager under ``directory`` (created if missing; local or gs://)."""
    options = ocp.CheckpointManagerOptions(
        max_to_keep=cfg.keep, enable_async_checkpointing=cfg.async_save, create=True
    )
    return ocp.CheckpointManager(epath.Path(resolve_path(directory)), options=options)


def save_checkpoint(
    manager: ocp.CheckpointManager, step: int, state: dict, data_iterator: Any | None
) -> None:
    """Start saving ``state`` (and the iterator's position) as ``step``; async if the manager is."""
    items = {STATE_ITEM: ocp.args.StandardSave(state)}
    if data_iterator is not None:
        items[DATA_ITEM] = grain.checkpoint.CheckpointSave(IteratorStateSnapshot(data_iterator))
    manager.save(step, args=ocp.args.Composite(**items), force=True)


def restore_checkpoint(
    manager: ocp.CheckpointManager,
    abstract_state: dict,
    data_iterator: Any | None,
    step: int | None = None,
    model_cfg: Any | None = None,
) -> tuple[dict, int]:
    """Restore the newest (or the given) complete step, directly into the shardings of ``abstract_state``.

    The iterator (if given) is restored in place. Returns ``(state, step)``. With ``model_cfg``, a
    checkpoint written in the other parameter layout (``model.scan_layers``: stacked or unrolled
    blocks) is restored in its own layout and converted, params and optimizer moments alike.
    """
    step = manager.latest_step() if step is None else step
    if step is None:
        raise CheckpointNotFoundError(f"--resume: no complete checkpoint in {manager.directory}")
    want = _layout(abstract_state.get("params"), model_cfg)
    stored = _stored_layout(epath.Path(manager.directory) / str(step) / STATE_ITEM, model_cfg, want)
    if stored is not None:
        target = layer_stacking.tree_to_layout(abstract_state, model_cfg, stored)
        state, step = restore_checkpoint(manager, target, data_iterator, step)
        shardings = jax.tree.map(lambda a: a.sharding, abstract_state)
        convert = jax.jit(
            lambda t: layer_stacking.tree_to_layout(t, model_cfg, want), out_shardings=shardings
        )
        return convert(state), step
    try:
        return _restore(manager, step, abstract_state, data_iterator, ()), int(step)
    except ValueError as err:
        legacy = tuple(key for key in _LEGACY_STATE_ITEMS if f"{key}:" in str(err))
        if not legacy:
            raise
    return _restore(manager, step, abstract_state, data_iterator, legacy), int(step)


def _layout(params: Any, model_cfg: Any | None) -> str | None:
    """``layer_stacking.layout_of(params)``, or None without a config or for another model's params."""
    if model_cfg is None:
        return None
    try:
        return layer_stacking.layout_of(params, model_cfg)
    except ValueError:
        return None


def _stored_layout(
    state_dir: epath.Path, model_cfg: Any | None, want: str | None, stored: Any = None
) -> str | None:
    """The checkpoint's parameter layout when it differs from ``want`` (else None).

    Read from the keys of the checkpoint's metadata only (``layer_stacking.layout_of``); None too
    without a config, or when the metadata cannot tell (the restore then reports the mismatch).
    """
    if want in (None, layer_stacking.EITHER):
        return None
    try:
        if stored is None:
            stored = ocp.StandardCheckpointer().metadata(state_dir).item_metadata["params"]
    except Exception:  # noqa: BLE001 - damaged or foreign metadata: the restore itself says what is wrong
        return None
    have = _layout(stored, model_cfg)
    return None if have in (None, want, layer_stacking.EITHER) else have


# Train-state entries that earlier versions saved and this one no longer keeps (the never-consumed
# ``rng`` key): restored from old checkpoints so that they still resume, then dropped.
_LEGACY_STATE_ITEMS = {"rng": jax.ShapeDtypeStruct((2,), jax.numpy.uint32)}


def _restore(manager, step: int, abstract_state: dict, data_iterator, legacy_keys: tuple[str, ...]) -> dict:
    target = dict(abstract_state)
    for key in legacy_keys:  # placed like the step counter (replicated)
        legacy = _LEGACY_STATE_ITEMS[key]
        target[key] = jax.ShapeDtypeStruct(
            legacy.shape, legacy.dtype, sharding=abstract_state["step"].sharding
        )
    items = {STATE_ITEM: ocp.args.StandardRestore(target)}
    if data_iterator is not None:
        items[DATA_ITEM] = grain.checkpoint.CheckpointRestore(IteratorStateRestorer(data_iterator))
    restored = manager.restore(step, args=ocp.args.Composite(**items))
    return {key: value for key, value in restored[STATE_ITEM].items() if key not in legacy_keys}


def set_aside(manager: ocp.CheckpointManager, step: int) -> str:
    """Rename step ``step``'s directory to ``skipped-<step>-<n>`` (kept for inspection, no longer a step).

    Used for a checkpoint that does not restore, so that the resumed run can save that step again.
    Returns the new path. Call on one process only.
    """
    root = epath.Path(manager.directory)
    n = 0
    while (root / f"skipped-{step}-{n}").exists():
        n += 1
    target = root / f"skipped-{step}-{n}"
    (root / str(step)).rename(target)
    manager.reload()
    return str(target)


class CheckpointMismatchError(ValueError):
    """A checkpoint's params do not fit this model; the message names the first differing parameter."""


class CheckpointUnreadableError(ValueError):
    """A complete-looking checkpoint whose metadata or arrays cannot be read (damaged files); the
    message names the step directory and what could not be read."""


def short_error(err: BaseException, limit: int = 200) -> str:
    """``Type: first line`` of an Orbax / TensorStore error, without its multi-line spec dump."""
    text = str(err).split("See full TensorStore details")[0].strip().splitlines()
    first = text[0].strip().rstrip(".") if text else ""
    return f"{type(err).__name__}: {first}"[:limit]


def resolve_path(path: str) -> str:
    """A local path made absolute against the current directory (Orbax wants absolute paths); URLs as is."""
    return path if "://" in path else os.path.abspath(path)


def workdir_checkpoint_dir(workdir: str) -> epath.Path:
    """Where ``python -m sato_jax.train`` wrote a workdir's checkpoints.

    ``WORKDIR/checkpoints`` unless the workdir's resolved ``config.yaml`` records a ``checkpoint.dir``
    (e.g. gs://...); read with plain YAML so that an older or foreign config still locates its steps.
    """
    workdir = epath.Path(workdir)
    config_path = workdir / "config.yaml"
    if config_path.is_file():
        try:
            recorded = (yaml.safe_load(config_path.read_text()) or {}).get("checkpoint", {}).get("dir")
        except (yaml.YAMLError, AttributeError):
            recorded = None
        if recorded:
            return epath.Path(resolve_path(str(recorded)))
    return workdir / "checkpoints"


def params_state_dir(path: str) -> epath.Path:
    """``path`` (local or gs://) may be a workdir, its checkpoint dir, or one step dir; → the step's ``state`` dir."""
    path = epath.Path(resolve_path(path))
    if (path / STATE_ITEM).is_dir():
        return path / STATE_ITEM
    if not path.is_dir():
        raise CheckpointNotFoundError(f"{path} does not exist")
    if (path / "config.yaml").is_file():  # a workdir: its checkpoints may live elsewhere
        root = workdir_checkpoint_dir(path)
    elif (path / "checkpoints").is_dir():
        root = path / "checkpoints"
    else:
        root = path
    steps = ocp.utils.checkpoint_steps(root) if root.is_dir() else []
    if not steps:
        raise CheckpointNotFoundError(f"no complete checkpoint under {root}")
    return root / str(max(steps)) / STATE_ITEM


def params_mismatch(
    manager: ocp.CheckpointManager, step: int, abstract_params: Any, model_cfg: Any = None
) -> str | None:
    """Why checkpoint ``step``'s params cannot restore into ``abstract_params`` (the first name or
    shape that differs, in the checkpoint's own layout of ``model.scan_layers``), read from its
    metadata only; None when they match or when the metadata cannot be read (the restore then says
    what is wrong)."""
    return stored_params_mismatch(
        epath.Path(manager.directory) / str(step) / STATE_ITEM, abstract_params, model_cfg
    )


def stored_params_mismatch(state_dir: epath.Path, abstract_params: Any, model_cfg: Any = None) -> str | None:
    """:func:`params_mismatch` for one step's ``state`` directory."""
    try:
        stored = ocp.StandardCheckpointer().metadata(state_dir).item_metadata["params"]
    except Exception:  # noqa: BLE001 - damaged or foreign metadata: left to the restore
        return None
    layout = _stored_layout(state_dir, model_cfg, _layout(abstract_params, model_cfg), stored)
    target = (
        abstract_params if layout is None else layer_stacking.to_layout(abstract_params, model_cfg, layout)
    )
    return _first_param_mismatch(stored, target)


def _first_param_mismatch(stored: Any, abstract_params: Any) -> str | None:
    """The first parameter whose presence or shape differs between checkpoint metadata and model."""
    stored_shapes = {
        jax.tree_util.keystr(k): tuple(m.shape) for k, m in jax.tree_util.tree_leaves_with_path(stored)
    }
    for key, leaf in jax.tree_util.tree_leaves_with_path(abstract_params):
        name = jax.tree_util.keystr(key)
        if name not in stored_shapes:
            return f"parameter {name} (shape {tuple(leaf.shape)}) is not in the checkpoint"
        if stored_shapes[name] != tuple(leaf.shape):
            return f"parameter {name} has shape {stored_shapes[name]} in the checkpoint but {tuple(leaf.shape)} in this model"
    model_names = {jax.tree_util.keystr(k) for k, _ in jax.tree_util.tree_leaves_with_path(abstract_params)}
    extra = sorted(set(stored_shapes) - model_names)
    if extra:
        return (
            f"the checkpoint has parameter {extra[0]} (shape {stored_shapes[extra[0]]}) that this model lacks"
        )
    return None


def load_params(path: str, abstract_params: Any, model_cfg: Any | None = None) -> Any:
    """Only the params of a checkpoint (stage II from I, stage III from I/II), in the given shardings.

    ``path``: a workdir (its checkpoint dir is found as :func:`workdir_checkpoint_dir` says), a
    checkpoint dir or one step dir; relative paths resolve against the current directory.
    ``abstract_params``: tree of ShapeDtypeStruct with ``.sharding``. Shapes are compared with the
    checkpoint's metadata before anything is read; a difference raises :class:`CheckpointMismatchError`,
    damaged metadata or array files :class:`CheckpointUnreadableError`.
    The step read is ``params_state_dir(path).parent``. With ``model_cfg`` (the model
    ``abstract_params`` belong to), params saved in the other layout of ``model.scan_layers``
    (stacked or unrolled blocks) are read in theirs and converted (``model/layer_stacking.py``).
    """
    state_dir = params_state_dir(path)
    try:
        stored = ocp.StandardCheckpointer().metadata(state_dir).item_metadata
    except Exception as err:  # noqa: BLE001 - Orbax raises many types for damaged metadata
        raise CheckpointUnreadableError(
            f"{state_dir.parent}: damaged checkpoint, its metadata cannot be read ({short_error(err)})"
        ) from None
    if stored is None:
        raise CheckpointUnreadableError(
            f"{state_dir.parent}: damaged checkpoint, its metadata (state/_METADATA) is missing or unreadable"
        )
    if "params" not in stored:
        raise CheckpointMismatchError(f"{state_dir} holds no params (not a train state, or damaged metadata)")
    want = _layout(abstract_params, model_cfg)
    layout = _stored_layout(state_dir, model_cfg, want, stored["params"])
    if layout is not None:
        params = load_params(path, layer_stacking.to_layout(abstract_params, model_cfg, layout))
        shardings = jax.tree.map(lambda a: a.sharding, abstract_params)
        convert = jax.jit(lambda p: layer_stacking.to_layout(p, model_cfg, want), out_shardings=shardings)
        return convert(params)
    problem = _first_param_mismatch(stored["params"], abstract_params)
    if problem:
        raise CheckpointMismatchError(f"{state_dir.parent}: {problem}")
    target = {"params": abstract_params}
    try:
        restored = ocp.PyTreeCheckpointer().restore(
            state_dir,
            args=ocp.args.PyTreeRestore(
                item=target,
                restore_args=ocp.checkpoint_utils.construct_restore_args(target),
                partial_restore=True,
            ),
        )
    except Exception as err:  # noqa: BLE001 - TensorStore raises many types for damaged array files
        raise CheckpointUnreadableError(
            f"{state_dir.parent}: damaged checkpoint, its params cannot be read ({short_error(err)})"
        ) from None
    return restored["params"]
