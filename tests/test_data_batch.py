"""The batch contract (sato_jax.data.batch): real pipeline batches match batch_spec exactly."""

from __future__ import annotations

import numpy as np
from test_data_packing import PACKED
from test_pipeline import TINY

from sato_jax.config import load_config
from sato_jax.data.batch import batch_spec, device_keys, is_packed, padding_row
from sato_jax.data.pipeline import make_dataset
from sato_jax.tokenizer import vocab


def _assert_matches(batch: dict, spec: dict) -> None:
    assert set(batch) == set(spec)
    for key, array in spec.items():
        assert batch[key].shape == array.shape, key
        assert batch[key].dtype == array.dtype, key


def _first_batch(overrides, split, **kwargs):
    data = load_config(None, overrides=overrides).data
    with make_dataset(data, split=split, process_index=0, process_count=1, **kwargs) as it:
        return next(it), data


def test_unpacked_train_and_eval_batches_match_batch_spec_exactly():
    for split in ("train", "eval"):
        batch, data = _first_batch(TINY, split)
        _assert_matches(batch, batch_spec(data.batch_size, data.window, data.num_points))
        assert not is_packed(batch)


def test_packed_train_batches_match_the_packed_batch_spec_and_eval_the_unpacked_one():
    batch, data = _first_batch(PACKED, "train", pack_align=3)
    spec = batch_spec(data.batch_size, data.window, data.num_points, pack=True, pack_slots=data.pack_slots)
    assert spec["points"].shape == (3, 3, 64, 6) and spec["example_id"].shape == (3, 3)
    _assert_matches(batch, spec)
    assert is_packed(batch)
    batch, data = _first_batch(PACKED, "eval")
    _assert_matches(batch, batch_spec(data.batch_size, data.window, data.num_points))


def test_only_example_id_is_host_only_and_device_keys_leave_it_out():
    for pack in (False, True):
        spec = batch_spec(2, 8, 4, pack=pack, pack_slots=2)
        assert [k for k, a in spec.items() if a.host_only] == ["example_id"]
        assert set(device_keys(pack=pack)) == set(spec) - {"example_id"}
    assert "segment_ids" in device_keys(pack=True) and "segment_ids" not in device_keys(pack=False)


def test_padding_row_is_pad_tokens_no_loss_zero_points_and_id_minus_one():
    row = padding_row(window=5, num_points=3)
    np.testing.assert_array_equal(row["inputs"], [vocab.PAD] * 5)
    np.testing.assert_array_equal(row["targets"], [vocab.PAD] * 5)
    assert not row["loss_mask"].any() and row["loss_mask"].shape == (5,)
    assert row["points"].shape == (3, 6) and not row["points"].any()
    assert row["example_id"] == -1 and row["example_id"].dtype == np.int32
