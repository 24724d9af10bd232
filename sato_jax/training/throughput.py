"""MFU, HFU and per-device throughput of the train records, from the step time already measured.

Two FLOP counts per train step, per device:

* **model FLOPs** (``sato_jax.model.flops.model_flops_per_step`` of the config and the global
  batch, ÷ devices): the forward and backward pass the model needs, without rematerialisation;
  ``mfu`` divides these by the step time and the device's peak;
* **compiled FLOPs** (XLA's ``cost_analysis()["flops"]`` of the compiled train step the loop runs,
  the SPMD-partitioned per-device program: backward, AdamW and any remat recompute as XLA counts
  them); ``hfu`` ("hardware FLOPs utilisation") divides these.

The peak is ``device_peaks.peak_per_device`` (the table's dense bf16 figure; on a CPU the matmul
peak measured once per process). Nothing here touches a device: the fields come from the host's
step time, so logging them adds no sync.
"""

from __future__ import annotations

import math
from typing import Any

from sato_jax.training.device_peaks import PeakPerDevice
from sato_jax.training.hooks import StepInfo


def compiled_flops_per_device(compiled) -> float | None:
    """XLA's FLOP count of a compiled (per-device, partitioned) program, or None where it gives none."""
    try:
        analysis = compiled.cost_analysis()
    except Exception:  # noqa: BLE001 - some backends do not implement it
        return None
    if isinstance(analysis, list):  # older JAX: one dict per computation
        analysis = analysis[0] if analysis else {}
    flops = (analysis or {}).get("flops")
    return float(flops) if flops is not None and math.isfinite(flops) and flops > 0 else None


def step_counts_loop_bodies_once(cfg) -> bool:
    """True when the train step of ``cfg`` runs part of its work in a loop: scanned layers
    (``model.scan_layers``) or the micro-batch loop (``train.grad_accum`` > 1, a ``lax.scan``).

    XLA's ``cost_analysis()`` counts a ``while`` body once, not once per trip, so the compiled
    FLOPs and bytes of such a step undercount it: no HFU from them.
    """
    from sato_jax.model.layer_stacking import loops_over_layers

    return loops_over_layers(cfg.model) or cfg.train.grad_accum > 1


def utilisation_fields(
    step_time_s: float,
    tokens_per_s: float,
    model_flops_per_device: float,
    compiled_flops_per_device: float | None,
    peak: PeakPerDevice,
    devices: int,
) -> dict:
    """``mfu``, ``hfu``, ``tflops_per_device_per_s`` (model FLOPs), ``tokens_per_s_per_device``.

    ``mfu`` / ``hfu`` are None without a peak (an accelerator the table lacks), ``hfu`` also
    without XLA's count.
    """
    rate = model_flops_per_device / step_time_s
    known = peak.flops_per_s is not None
    return {
        "mfu": rate / peak.flops_per_s if known else None,
        "hfu": compiled_flops_per_device / step_time_s / peak.flops_per_s
        if known and compiled_flops_per_device is not None
        else None,
        "tflops_per_device_per_s": rate / 1e12,
        "tokens_per_s_per_device": tokens_per_s / devices,
    }


class ThroughputFields:
    """The train record's utilisation fields (``LogHook(fields=[...])``), from its ``step_time_s``.

    ``model_flops_per_step``: the whole global batch's model FLOPs; ``devices``: the mesh's size.
    The compiled step's FLOPs are read once, from the program in ``info.compiled``.

    ``compiled_counts_loops_once``: the step scans its layers (``model.scan_layers``), so XLA's count
    holds each loop body once; ``hfu`` is then None rather than an undercount.
    """

    def __init__(
        self,
        model_flops_per_step: float,
        peak: PeakPerDevice,
        devices: int,
        compiled_counts_loops_once: bool = False,
    ):
        self.model_flops_per_device = model_flops_per_step / devices
        self.peak, self.devices = peak, devices
        self._compiled_flops: float | None = None
        self._read = compiled_counts_loops_once  # never read: hfu stays None

    def compiled_flops(self, compiled: Any) -> float | None:
        if not self._read and compiled is not None:
            self._compiled_flops, self._read = compiled_flops_per_device(compiled), True
        return self._compiled_flops

    def __call__(self, info: StepInfo, record: dict) -> dict:
        return utilisation_fields(
            record["step_time_s"],
            record["tokens_per_s"],
            self.model_flops_per_device,
            self.compiled_flops(info.compiled),
            self.peak,
            self.devices,
        )
