"""Sequence packing (sato_jax.data.packing): row layout, every example intact, exact resume."""

from __future__ import annotations

import numpy as np
import pytest

from sato_jax.config import load_config
from sato_jax.data.packing import PackedRows, example_length
from sato_jax.data.pipeline import make_dataset
from sato_jax.tokenizer import vocab

# Parametric meshes are 56-412 tokens in quad mode: several fit a 512-token row.
PACKED = [
    "data.source=parametric",
    "data.mode=quad",
    "data.parametric.num_train=40",
    "data.parametric.num_heldout=6",
    "data.window=512",
    "data.num_points=64",
    "data.batch_size=3",
    "data.filters.min_faces=1",
    "data.filters.max_faces=200",
    "data.pack=true",
    "data.pack_slots=3",
    "model.shortening=[3]",
    "model.levels=[1,1,1]",
]


def _cfg(*extra):
    return load_config(None, overrides=[*PACKED, *extra])


def _dataset(cfg, split="train"):
    """The pipeline of process 0 of 1, packed rows aligned to the model's prod(shortening) = 3."""
    return make_dataset(cfg.data, split=split, pack_align=3, process_index=0, process_count=1)


def _batches(it, n):
    return [next(it) for _ in range(n)]


def _segments(batch):
    """Every packed example of a batch: (example_id, inputs, targets, points), in slot order."""
    out = []
    for row in range(batch["inputs"].shape[0]):
        for slot in np.flatnonzero(batch["example_id"][row] >= 0):
            where = np.flatnonzero(batch["segment_ids"][row] == slot + 1)
            counted = where[batch["loss_mask"][row, where]]
            out.append(
                (
                    int(batch["example_id"][row, slot]),
                    batch["inputs"][row, counted],
                    batch["targets"][row, counted],
                    batch["points"][row, slot],
                )
            )
    return out


def _example(inputs, targets, mask, example_id=0, points=None):
    return {
        "inputs": np.asarray(inputs, np.int32),
        "targets": np.asarray(targets, np.int32),
        "loss_mask": np.asarray(mask, bool),
        "points": np.zeros((4, 6), np.float32) if points is None else points,
        "example_id": np.int32(example_id),
    }


def _short(length, window, example_id):
    inputs = np.full(window, vocab.PAD, np.int32)
    targets = np.full(window, vocab.PAD, np.int32)
    inputs[:length] = np.arange(length) + 10
    targets[:length] = np.arange(length) + 11
    return _example(
        inputs, targets, targets != vocab.PAD, example_id, np.full((4, 6), example_id, np.float32)
    )


def test_examples_start_at_multiples_of_the_alignment_and_pads_keep_their_segment():
    rows = PackedRows(rows=2, window=24, slots=3, num_points=4, align=3)
    for example_id, length in enumerate([5, 7, 4, 20]):
        assert rows.add(_short(length, 24, example_id))
    batch = rows.arrays()
    # first fit: 5 → row 0 [0, 5) padded to 6; 7 → row 0 [6, 13) padded to 15; 4 → row 0 [15, 19);
    # 20 fits no gap of row 0 → row 1.
    np.testing.assert_array_equal(batch["segment_ids"][0, :21], [1] * 6 + [2] * 9 + [3] * 6)
    np.testing.assert_array_equal(batch["segment_ids"][0, 21:], 0)
    np.testing.assert_array_equal(batch["segment_ids"][1], [1] * 21 + [0] * 3)
    np.testing.assert_array_equal(batch["inputs"][0, 6:13], np.arange(7) + 10)
    assert batch["inputs"][0, 5] == vocab.PAD and not batch["loss_mask"][0, 5]
    np.testing.assert_array_equal(batch["example_id"], [[0, 1, 2], [3, -1, -1]])
    np.testing.assert_array_equal(batch["points"][1, 0], 3)
    assert not rows.add(_short(20, 24, 4))  # no row has 20 free positions: the batch is full


def test_a_row_takes_at_most_pack_slots_examples():
    rows = PackedRows(rows=1, window=64, slots=2, num_points=4, align=1)
    assert rows.add(_short(3, 64, 0)) and rows.add(_short(3, 64, 1))
    assert not rows.add(_short(3, 64, 2))


def test_example_length_counts_pairs_up_to_the_last_target():
    assert example_length(_short(7, 16, 0)) == 7
    assert example_length(_example([0] * 4, [vocab.PAD] * 4, [False] * 4)) == 0


def test_packed_batches_hold_every_example_of_the_unpacked_stream_intact_and_in_order():
    packed = _dataset(_cfg())
    plain = _dataset(_cfg("data.pack=false", "data.batch_size=1"))
    batches = _batches(packed, 6)
    for batch in batches:
        assert batch["points"].shape == (3, 3, 64, 6) and batch["example_id"].shape == (3, 3)
        assert batch["segment_ids"].shape == batch["inputs"].shape == (3, 512)
        assert not batch["loss_mask"][batch["segment_ids"] == 0].any()
    segments = [seg for batch in batches for seg in _segments(batch)]
    # First fit keeps each batch's examples in stream order within a row; compare as a multiset per batch.
    reference = {}
    for _ in range(len(segments)):
        row = next(plain)
        n = example_length({k: v[0] for k, v in row.items()})
        reference.setdefault(int(row["example_id"][0]), []).append(
            (row["inputs"][0, :n], row["targets"][0, :n], row["points"][0])
        )
    for example_id, inputs, targets, points in segments:
        match = reference[example_id].pop(0)
        np.testing.assert_array_equal(inputs, match[0])
        np.testing.assert_array_equal(targets, match[1])
        np.testing.assert_array_equal(points, match[2])
    fill = np.mean([b["loss_mask"].mean() for b in batches])
    assert fill > 0.6, f"rows only {fill:.0%} real targets"
    packed.close()
    plain.close()


def test_restoring_a_packed_state_yields_exactly_the_batches_that_followed():
    it = _dataset(_cfg())
    _batches(it, 5)  # 40 training meshes, ~8 per batch: crosses an epoch, with an example pending
    state = it.get_state()
    following = _batches(it, 3)
    fresh = _dataset(_cfg())
    fresh.set_state(state)
    again = _batches(fresh, 3)
    for a, b in zip(following, again):
        assert a.keys() == b.keys()
        for key in a:
            np.testing.assert_array_equal(a[key], b[key])
    assert fresh.counts == it.counts


def test_the_eval_split_stays_unpacked():
    it = _dataset(_cfg(), split="eval")
    batch = next(it)
    assert "segment_ids" not in batch and batch["points"].shape == (3, 64, 6)


def test_pack_slots_below_one_is_refused():
    with pytest.raises(Exception, match="pack_slots"):
        _cfg("data.pack_slots=0")
