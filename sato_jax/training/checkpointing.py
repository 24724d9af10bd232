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
from etils import epath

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
    directory = directory if "://" in directory else os.path.abspath(directory)
    return ocp.CheckpointManager(epath.Path(directory), options=options)


def save_checkpoint(
    manager: ocp.CheckpointManager, step: int, state: dict, data_iterator: Any | None
) -> None:
    """Start saving ``state`` (and the iterator's position) as ``step``; async if the manager is."""
    items = {STATE_ITEM: ocp.args.StandardSave(state)}
    if data_iterator is not None:
        items[DATA_ITEM] = grain.checkpoint.CheckpointSave(IteratorStateSnapshot(data_iterator))
    manager.save(step, args=ocp.args.Composite(**items), force=True)


def restore_checkpoint(
    manager: ocp.CheckpointManager, abstract_state: dict, data_iterator: Any | None, step: int | None = None
) -> tuple[dict, int]:
    """Restore the newest (or the given) complete step, directly into the shardings of ``abstract_state``.

    The iterator (if given) is restored in place. Returns ``(state, step)``.
    """
    step = manager.latest_step() if step is None else step
    if step is None:
        raise CheckpointNotFoundError(f"--resume: no complete checkpoint in {manager.directory}")
    target = dict(abstract_state)
    legacy_keys = _legacy_state_keys(manager, step)
    for key in legacy_keys:  # placed like the step counter (replicated)
        legacy = _LEGACY_STATE_ITEMS[key]
        target[key] = jax.ShapeDtypeStruct(legacy.shape, legacy.dtype, sharding=abstract_state["step"].sharding)
    items = {STATE_ITEM: ocp.args.StandardRestore(target)}
    if data_iterator is not None:
        items[DATA_ITEM] = grain.checkpoint.CheckpointRestore(IteratorStateRestorer(data_iterator))
    restored = manager.restore(step, args=ocp.args.Composite(**items))
    state = {key: value for key, value in restored[STATE_ITEM].items() if key not in legacy_keys}
    return state, int(step)


# Train-state entries that earlier versions saved and this one no longer keeps (the never-consumed
# ``rng`` key): restored from old checkpoints so that they still resume, then dropped.
_LEGACY_STATE_ITEMS = {"rng": jax.ShapeDtypeStruct((2,), jax.numpy.uint32)}


def _legacy_state_keys(manager: ocp.CheckpointManager, step: int) -> tuple[str, ...]:
    """The legacy entries present in checkpoint ``step`` (read from its metadata, not its arrays)."""
    state_dir = epath.Path(manager.directory) / str(step) / STATE_ITEM
    tree = ocp.StandardCheckpointer().metadata(state_dir).item_metadata
    return tuple(key for key in _LEGACY_STATE_ITEMS if key in tree)


def _resolve_state_dir(path: str) -> epath.Path:
    """``path`` (local or gs://) may be a workdir, its ``checkpoints`` dir, or one step dir; → the step's ``state`` dir."""
    path = epath.Path(path)
    if (path / STATE_ITEM).is_dir():
        return path / STATE_ITEM
    root = path / "checkpoints" if (path / "checkpoints").is_dir() else path
    if not root.is_dir():
        raise CheckpointNotFoundError(f"train.init_from: {path} does not exist")
    steps = ocp.utils.checkpoint_steps(root)
    if not steps:
        raise CheckpointNotFoundError(f"train.init_from: no complete checkpoint under {path}")
    return root / str(max(steps)) / STATE_ITEM


def load_params(path: str, abstract_params: Any) -> Any:
    """Only the params of a checkpoint (stage II from I, stage III from I/II), in the given shardings.

    ``abstract_params``: tree of ShapeDtypeStruct with ``.sharding``; shapes must match the checkpoint.
    """
    state_dir = _resolve_state_dir(path)
    target = {"params": abstract_params}
    restored = ocp.PyTreeCheckpointer().restore(
        state_dir,
        args=ocp.args.PyTreeRestore(
            item=target,
            restore_args=ocp.checkpoint_utils.construct_restore_args(target),
            partial_restore=True,
        ),
    )
    params = restored["params"]
    mismatched = [
        jax.tree_util.keystr(k)
        for (k, a), b in zip(jax.tree_util.tree_leaves_with_path(abstract_params), jax.tree.leaves(params))
        if a.shape != b.shape
    ]
    if mismatched:
        raise ValueError(f"train.init_from: parameter shapes differ from this model's at {mismatched[:5]}")
    return params
