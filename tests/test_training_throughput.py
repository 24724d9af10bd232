"""MFU / HFU fields (sato_jax.training.throughput) and the per-device peak they divide by."""

from __future__ import annotations

import pytest

from sato_jax.training.device_peaks import PeakPerDevice, peak_per_device
from sato_jax.training.throughput import compiled_flops_per_device, utilisation_fields


def test_mfu_uses_model_flops_and_hfu_the_compiled_count_against_the_same_peak():
    peak = PeakPerDevice(1e12, "test")
    fields = utilisation_fields(
        step_time_s=0.5, tokens_per_s=8000.0, model_flops_per_device=2e11,
        compiled_flops_per_device=3e11, peak=peak, devices=4,
    )  # fmt: skip
    assert fields == pytest.approx(
        {"mfu": 0.4, "hfu": 0.6, "tflops_per_device_per_s": 0.4, "tokens_per_s_per_device": 2000.0}
    )


def test_without_a_known_peak_mfu_and_hfu_are_null_but_the_rates_are_kept():
    fields = utilisation_fields(1.0, 100.0, 1e12, None, PeakPerDevice(None, "unknown part"), 1)
    assert fields["mfu"] is None and fields["hfu"] is None and fields["tflops_per_device_per_s"] == 1.0


def test_accelerator_peaks_come_from_the_table_per_device_as_jax_enumerates_them():
    assert peak_per_device("NVIDIA H100 80GB HBM3", "gpu", 8).flops_per_s == 989e12
    assert peak_per_device("TPU v5 lite", "tpu", 4).flops_per_s == 197e12
    assert peak_per_device("TPU v4", "tpu", 8).flops_per_s == 275e12 / 2  # two TensorCores per chip
    unknown = peak_per_device("Some Future Accelerator", "gpu", 1)
    assert unknown.flops_per_s is None and "Some Future Accelerator" in unknown.source


def test_compiled_flops_read_from_cost_analysis_in_either_shape_and_none_without_a_count():
    class Compiled:
        def __init__(self, analysis):
            self.analysis = analysis

        def cost_analysis(self):
            return self.analysis

    assert compiled_flops_per_device(Compiled({"flops": 12.0})) == 12.0
    assert compiled_flops_per_device(Compiled([{"flops": 7.0}])) == 7.0  # older JAX: one dict per computation
    assert compiled_flops_per_device(Compiled({})) is None
    assert compiled_flops_per_device(Compiled({"flops": -1.0})) is None  # XLA's "unknown"


def test_a_scanned_step_logs_no_hfu_because_xla_counts_each_loop_body_once():
    import jax
    import jax.numpy as jnp

    from sato_jax.config import load_config
    from sato_jax.model.layer_stacking import loops_over_layers
    from sato_jax.training.hooks import StepInfo
    from sato_jax.training.throughput import ThroughputFields, step_counts_loop_bodies_once

    def ten_matmuls(x, scanned: bool):
        if scanned:
            return jax.lax.scan(lambda h, _: (h @ h, None), x, None, length=10)[0]
        for _ in range(10):
            x = x @ x
        return x

    x = jnp.ones((64, 64), jnp.float32)
    step = jax.jit(ten_matmuls, static_argnums=1)
    counts = {s: compiled_flops_per_device(step.lower(x, s).compile()) for s in (True, False)}
    assert counts[True] < 0.2 * counts[False]  # the reason: one body counted, not ten

    stage1 = load_config("configs/stage1_tri.yaml")
    assert stage1.model.scan_layers and loops_over_layers(stage1.model)
    assert not loops_over_layers(load_config("configs/tiny.yaml").model)
    # The micro-batch loop is a scan too: its body is counted once as well.
    assert step_counts_loop_bodies_once(stage1)
    assert not step_counts_loop_bodies_once(load_config("configs/tiny.yaml"))
    assert step_counts_loop_bodies_once(load_config("configs/tiny.yaml", ["train.grad_accum=2"]))
    fields = ThroughputFields(1e9, PeakPerDevice(1e12, "test"), 1, compiled_counts_loops_once=True)
    info = StepInfo(1, 1, {}, {}, 0, {}, 0.0, compiled=step.lower(x, True).compile())
    record = fields(info, {"step_time_s": 1.0, "tokens_per_s": 10.0})
    assert record["hfu"] is None and record["mfu"] == pytest.approx(1e-3)
