"""The Grain input pipeline: meshes → filtered, rotated, tokenized, point-sampled token windows.

``make_dataset(data_cfg, split=..., global_batch_size=..., pack_align=..., eval_every=...)`` builds,
per JAX process::

    MapDataset.range(N_split)[process_index::process_count]    # disjoint shards, union = split
      .shuffle(seed).repeat()                                  # train: infinite, reshuffled per epoch
      .map_with_index(ExampleFn)                               # load → filter → rotate → encode → sample → crop
      .to_iter_dataset(ReadOptions) [.mp_prefetch(workers)]
    → ExampleStream                                            # drops / pads rejects, counts them
    → MeshBatchIterator                                        # stacks batches
      (PackedBatchIterator with data.pack, train split)        # several meshes per row (data/packing.py)

Batches follow ``sato_jax.data.batch.batch_spec`` (keys, shapes, dtypes; ``example_id`` host only).

Per-example randomness comes from ``np.random.SeedSequence([seed, split, epoch, example_id])``
only, so batches do not depend on worker count, prefetching or process layout.

Crop-start distribution: for a full sequence ``s`` of ``L`` tokens (BOS … EOS) there are
``L - 1`` (input, target) pairs. If ``L - 1 <= window`` the window starts at 0 (padded with
PAD). Otherwise ``crop_start`` draws ``i`` uniformly over ``{−(W−1), …, last + W − 1}`` and clamps
it to ``[0, last]`` (``last = L − 1 − W``, the last full window): every position, BOS context and
EOS target included, is covered about equally often, and every window is full. ``inputs =
s[i:i+W]``, ``targets = s[i+1:i+W+1]``, ``loss_mask = targets != PAD``.

Eval split: finite, one pass, no shuffle, the same augmentation every time (epoch 0).
Every process yields the same number of batches (``ceil(ceil(N_eval / P) / B)``): the
missing rows, and rejected meshes, are all-PAD rows with ``loss_mask`` False, so
multi-process evaluation stays in lock-step.

Nothing is dropped silently: an unreadable mesh, and a mesh file whose malformed OBJ face records
the reader skipped (the mesh is used without them), are each said by a ``log.warning`` naming the
file (with the count of skipped records) every time they are read (``data/example_stream.py``).

Over ~300 lines on purpose: the per-example function, the id stages and their assembly are one
pipeline whose determinism argument is easiest to check in one place (the example stream, its
reject counts and checkpoint state: ``data/example_stream.py``).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import grain
import numpy as np

from sato_jax.data.batch import batch_spec, padding_row
from sato_jax.data.config import DataConfig
from sato_jax.data.example_stream import ExampleStream, StreamBatchIterator
from sato_jax.data.filters import filter_mesh, load_reject_reason
from sato_jax.data.packing import PackedBatchIterator
from sato_jax.data.sources import DataError, make_source
from sato_jax.mesh import Mesh, normalize_vertices, sample_surface, skipped_faces_note
from sato_jax.tokenizer import vocab

_SPLIT_SALT = {"train": 0, "eval": 1}
_SPLIT_SEED = 0x5A70  # the train/eval split ignores data.seed, so reshuffling keeps the eval set


# ----------------------------------------------------------------------------- pure example ops
def rotate_z(vertices: np.ndarray, quarter_turns: int) -> np.ndarray:
    """Rotate (N, 3) points by ``quarter_turns`` × 90° counter-clockwise about +z, exactly.

    Uses only permutation and negation of x, y (no sin/cos), so coordinates stay bit-exact.
    """
    v = np.asarray(vertices)
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    k = int(quarter_turns) % 4
    if k == 0:
        return v.copy()
    if k == 1:
        return np.stack([-y, x, z], axis=1)
    if k == 2:
        return np.stack([-x, -y, z], axis=1)
    return np.stack([y, -x, z], axis=1)


def crop_start(num_tokens: int, window: int, rng: np.random.Generator) -> int:
    """Start of the training window over a sequence of ``num_tokens`` tokens (BOS … EOS).

    A window at start s holds inputs ``s .. s+W−1`` and targets ``s+1 .. s+W``; ``last = L−1−W`` is
    the start of the last full window (its last target is EOS). Drawing s uniformly over the full
    windows ``[0, last]`` would cover a position p < W in only p+1 windows and the BOS / EOS windows
    once in ``last+1`` draws, so the start of a mesh and when to stop would be learnt almost only from
    short meshes. Instead s is uniform over ``[−(W−1), last+W−1]`` and clamped to ``[0, last]``: the
    clamped mass lands on the BOS and EOS windows, every position is covered by W (±1) of the
    ``last+2W−1`` outcomes, and every window stays full. Sequences with ``L−1 ≤ W`` start at 0.
    One ``rng.integers`` draw, so the choice is deterministic under the pipeline's seed.
    """
    last = num_tokens - 1 - window
    if last <= 0:
        return 0
    return int(np.clip(rng.integers(-(window - 1), last + window), 0, last))


def crop_window(tokens: np.ndarray, start: int, window: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(inputs, targets) = (s[i:i+W], s[i+1:i+W+1]) padded with PAD; loss_mask = targets != PAD.

    tokens: (L,) int. Returns int32 (W,), int32 (W,), bool (W,).
    """
    s = np.asarray(tokens, np.int32)
    padded = np.full(start + window + 1, vocab.PAD, np.int32)
    tail = s[start : start + window + 1]
    padded[start : start + len(tail)] = tail
    inputs, targets = padded[start : start + window], padded[start + 1 : start + window + 1]
    return inputs, targets, targets != vocab.PAD


@dataclasses.dataclass(frozen=True)
class ExampleInfo:
    """What :func:`make_example` chose (for tests and debugging)."""

    quarter_turns: int
    start: int
    tokens: np.ndarray  # (L,) int32, the full sequence BOS … EOS


def make_example(
    mesh: Mesh, seed_seq: np.random.SeedSequence, *, mode: str, uv: bool, window: int, num_points: int
) -> tuple[dict[str, np.ndarray], ExampleInfo]:
    """One training example from one (filtered) mesh.

    Returns ({inputs int32 (W,), targets int32 (W,), loss_mask bool (W,), points float32 (P, 6)},
    info). Points are xyz + unit normal in the token frame: rotated, bbox centre at the origin,
    longest side 1.
    """
    from sato_jax.tokenizer import encode

    rot_rng, pts_rng, crop_rng = (np.random.default_rng(s) for s in seed_seq.spawn(3))
    k = int(rot_rng.integers(0, 4))
    vertices = normalize_vertices(rotate_z(mesh.vertices, k))
    island = mesh.face_island if uv else None
    tokens = np.asarray(encode(vertices, mesh.faces, mode=mode, face_island=island), np.int32)
    xyz, normals = sample_surface(vertices, mesh.faces, num_points, pts_rng)
    start = crop_start(len(tokens), window, crop_rng)
    inputs, targets, mask = crop_window(tokens, start, window)
    points = np.concatenate([xyz, normals], axis=1).astype(np.float32)
    example = {"inputs": inputs, "targets": targets, "loss_mask": mask, "points": points}
    return example, ExampleInfo(quarter_turns=k, start=start, tokens=tokens)


# ----------------------------------------------------------------------------- grain stages
def split_ids(num_items: int, eval_fraction: float) -> dict[str, np.ndarray]:
    """Source indices of the train / eval splits: a fixed-seed permutation, eval = its first part.

    n_eval = ceil(eval_fraction × N), at most N - 1 (train keeps at least one item).
    """
    n_eval = min(math.ceil(eval_fraction * num_items), max(num_items - 1, 0)) if eval_fraction > 0 else 0
    perm = np.random.default_rng(_SPLIT_SEED).permutation(num_items)
    return {"eval": np.sort(perm[:n_eval]), "train": np.sort(perm[n_eval:])}


class ExampleFn:
    """Grain ``map_with_index`` transform: (position, example id or -1) → example / reject / padding.

    A picklable object (copied into worker processes); state-free apart from its config.
    """

    def __init__(self, source, cfg: DataConfig, *, split: str, shard_len: int):
        self.source, self.cfg, self.split, self.shard_len = source, cfg, split, shard_len

    def __call__(self, position: int, example_id: Any) -> dict[str, Any]:
        example_id = int(example_id)
        if example_id < 0:
            return {"padding": True}
        epoch = position // self.shard_len if self.split == "train" else 0
        cfg = self.cfg
        try:
            mesh = self.source.load(example_id)
        except Exception as err:  # MeshLoadError, or anything a broken file makes a loader raise
            # Said by the consuming iterator, in order (a prefetch thread still loading after the
            # iterator closed would otherwise log after the run's last line).
            reason = load_reject_reason(err)
            return {"reject": reason, "warning": f"data: skipping a mesh ({reason.replace('_', ' ')}): {err}"}
        # Face records the OBJ reader skipped: said with the example (the iterator logs it).
        said = {}
        if mesh.skipped_faces:  # name() only then: some sources compute it
            note = skipped_faces_note(self.source.name(example_id), mesh.skipped_faces, mesh.first_skip)
            said = {"warning": f"data: {note}"}
        result = filter_mesh(mesh, cfg.filters, uv=cfg.uv)
        if not result.accepted:
            return {"reject": result.reason, **said}
        seed_seq = np.random.SeedSequence([cfg.seed, _SPLIT_SALT[self.split], epoch, example_id])
        try:
            example, _ = make_example(
                result.mesh, seed_seq, mode=cfg.mode, uv=cfg.uv, window=cfg.window, num_points=cfg.num_points
            )
        except Exception as err:  # counted, never fatal: one odd mesh must not stop training
            name = self.source.name(example_id)
            return {"reject": "process_error", "warning": f"data: processing {name} failed: {err!r}"}
        return {**example, "example_id": np.int32(example_id), **said}


class MeshBatchIterator(StreamBatchIterator):
    """Stacks the stream's examples into batches of ``batch_spec(batch_size, window, num_points)``.

    The last eval batch is topped up with padding rows. Counts, state and close() are the stream's
    (:class:`sato_jax.data.example_stream.StreamBatchIterator`).
    """

    def __init__(self, stream: ExampleStream, *, batch_size: int, window: int, num_points: int):
        super().__init__(stream)
        self._batch_size = batch_size
        self._keys = tuple(batch_spec(batch_size, window, num_points))
        self._padding = padding_row(window, num_points)

    def __next__(self) -> dict[str, np.ndarray]:
        rows: list[dict[str, np.ndarray]] = []
        exhausted = False
        while len(rows) < self._batch_size:
            try:
                rows.append(next(self.stream))
            except StopIteration:
                exhausted = True
                break
        if exhausted and not rows:
            raise StopIteration
        rows.extend([self._padding] * (self._batch_size - len(rows)))  # only the last eval batch
        return {key: np.stack([row[key] for row in rows]) for key in self._keys}


def resolve_batch_size(data_batch_size: int | None, global_batch_size: int | None, process_count: int) -> int:
    """Per-process batch: ``data.batch_size``, else ``train.batch_size`` / process_count (must divide)."""
    if data_batch_size is not None:
        return data_batch_size
    if global_batch_size is None:
        raise ValueError("data.batch_size is unset and no global batch size (train.batch_size) was given")
    if global_batch_size % process_count:
        raise ValueError(
            f"train.batch_size={global_batch_size} is not divisible by process_count={process_count}; "
            "set data.batch_size (per process) or change train.batch_size"
        )
    return global_batch_size // process_count


def example_id_dataset(
    ids: np.ndarray, *, split: str, seed: int, process_index: int, process_count: int
) -> grain.MapDataset:
    """The source indices one process visits, as a Grain MapDataset.

    train: this process's shard ``ids[process_index::process_count]``, shuffled with ``seed``
    and repeated forever (Grain folds the epoch into the shuffle seed: a new order per epoch).
    eval: the shard of ``ids`` padded with -1 to ``ceil(len(ids) / process_count)`` per process,
    in order, once.
    """
    if split == "train":
        shard = ids[process_index::process_count]
        if len(shard) == 0:
            raise DataError(
                f"data: {len(ids)} training items cannot feed {process_count} processes "
                f"(process {process_index} would get none)"
            )
        return grain.MapDataset.source(shard.tolist()).shuffle(seed=seed).repeat(None)
    per_process = math.ceil(len(ids) / process_count)
    padded = np.full(per_process * process_count, -1, np.int64)
    padded[: len(ids)] = ids
    return grain.MapDataset.source(padded[process_index::process_count].tolist())


def _allow_grain_workers() -> None:
    # Grain <= 0.2.18 reads absl flags inside mp_prefetch and fails outside absl.app (SPEC §8).
    from absl import flags

    if not flags.FLAGS.is_parsed():
        flags.FLAGS.mark_as_parsed()


def make_dataset(
    data: DataConfig,
    *,
    split: str = "train",
    global_batch_size: int | None = None,
    pack_align: int | None = None,
    eval_every: int = 0,
    process_index: int | None = None,
    process_count: int | None = None,
) -> StreamBatchIterator:
    """The data iterator of one JAX process (see the module docstring for the exact contract).

    data: the data config. split: "train" (infinite, reshuffled every epoch) or "eval" (finite, one
    pass, padded to equal batch counts across processes). What the pipeline needs from outside the
    data config is passed in:

    - ``global_batch_size`` (``train.batch_size``): rows per step over all processes, split evenly
      when ``data.batch_size`` (per process) is unset;
    - ``pack_align`` (the model's ``prod(shortening)``): where packed examples may start; required
      for the packed (``data.pack``) train split;
    - ``eval_every`` (``train.eval_every``): > 0 makes an empty eval split an error now, when the
      train split is built, rather than at the first eval.

    process_index / process_count default to ``jax.process_index() / jax.process_count()``.
    Returns a :class:`MeshBatchIterator`, or a :class:`~sato_jax.data.packing.PackedBatchIterator`
    for the packed train split.
    """
    if split not in _SPLIT_SALT:
        raise ValueError(f"split must be 'train' or 'eval', got {split!r}")
    packed = data.pack and split == "train"
    if packed and pack_align is None:
        raise ValueError(
            "data.pack needs pack_align: the model's prod(shortening), where packed examples start"
        )
    if process_index is None or process_count is None:
        import jax

        process_index = jax.process_index() if process_index is None else process_index
        process_count = jax.process_count() if process_count is None else process_count
    if not 0 <= process_index < process_count:
        raise ValueError(f"need 0 <= process_index < process_count, got {process_index}, {process_count}")
    batch_size = resolve_batch_size(data.batch_size, global_batch_size, process_count)
    source = make_source(data)
    # A source with its own split (parametric: held-out strata) keeps it; others are permuted.
    own_split = hasattr(source, "splits")
    splits = source.splits() if own_split else split_ids(len(source), data.eval_fraction)
    ids = splits[split]
    how = "the source's own split" if own_split else f"eval_fraction={data.eval_fraction}"
    if len(ids) == 0:
        raise DataError(f"data: the {split} split is empty ({len(source)} source items, {how})")
    if split == "train" and eval_every and len(splits["eval"]) == 0:  # found now, not at the first eval
        raise DataError(
            f"data: train.eval_every={eval_every} but the eval split is empty ({len(source)} source items, "
            f"{how}); raise data.eval_fraction (data.parametric.num_validation or num_heldout) or set train.eval_every=0"
        )
    ds = example_id_dataset(
        ids, split=split, seed=data.seed, process_index=process_index, process_count=process_count
    )
    shard_len = len(ids[process_index::process_count]) if split == "train" else len(ds)
    ds = ds.map_with_index(ExampleFn(source, data, split=split, shard_len=shard_len))
    read = grain.ReadOptions(num_threads=data.read_threads, prefetch_buffer_size=data.prefetch)
    it_ds = ds.to_iter_dataset(read)
    if data.worker_count > 0:
        _allow_grain_workers()
        it_ds = it_ds.mp_prefetch(
            grain.MultiprocessingOptions(
                num_workers=data.worker_count, per_worker_buffer_size=data.worker_buffer_size
            )
        )
    stream = ExampleStream(
        iter(it_ds),
        padding=padding_row(data.window, data.num_points),
        pad_rejects=split == "eval",
        # Between two draws of the one accepted mesh of a shard lie at most 2 (n − 1) rejects (it can
        # come first in one epoch's order and last in the next): 2n − 1 in a row means none passes.
        max_consecutive_rejects=data.max_consecutive_rejects or 2 * shard_len - 1,
    )
    shape = dict(batch_size=batch_size, window=data.window, num_points=data.num_points)
    if packed:
        return PackedBatchIterator(stream, slots=data.pack_slots, align=pack_align, **shape)
    return MeshBatchIterator(stream, **shape)
