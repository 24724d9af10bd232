"""The one table of accelerator peaks: dense bf16 FLOP/s, HBM capacity and bandwidth per chip.

``device_peak(device_kind)`` matches JAX's ``Device.device_kind`` against the table (first match
wins, so the more specific names come first) and returns a :class:`DevicePeak` or None. The MFU
that the trainer logs, the compile plan's roofline and the benchmarks all read this table.

Figures are per chip as JAX enumerates devices, except TPU v4, whose chip has two TensorCores that
libtpu enumerates as two devices in some topologies (``per_device_divisor``). Dense (no sparsity)
bf16 peaks; HBM in GiB as the vendor states it (GB in the datasheets → GiB here where the vendor
means 2^30, else decimal GB converted). Sources are the vendors' product pages / datasheets,
named per row.

:func:`peak_per_device` is what the trainer's MFU divides by: the table's figure per device, or on
a CPU (no table row) the float32 matmul peak measured once per process (:func:`measure_matmul_peak`,
shared with ``python -m benchmarks.train``).
"""

from __future__ import annotations

import dataclasses
import functools
import os
import time

GB = 1e9
GIB = 2**30


@dataclasses.dataclass(frozen=True)
class DevicePeak:
    """One accelerator's per-chip peaks. ``match``: a substring of ``device_kind`` (case-insensitive)."""

    match: str
    name: str
    bf16_flops_per_s: float
    hbm_bytes: float
    hbm_bytes_per_s: float
    source: str
    per_device_divisor: int = 1  # devices per chip as JAX may enumerate them (v4: 2 TensorCores)


DEVICE_PEAKS: tuple[DevicePeak, ...] = (
    DevicePeak("H100 PCIe", "NVIDIA H100 PCIe", 756e12, 80 * GB, 2.0e12,
               "NVIDIA H100 Tensor Core GPU datasheet (PCIe: 756 TFLOPS bf16 dense, 80 GB, 2.0 TB/s)"),
    DevicePeak("H100", "NVIDIA H100 SXM", 989e12, 80 * GB, 3.35e12,
               "NVIDIA H100 Tensor Core GPU datasheet (SXM: 989 TFLOPS bf16 dense, 80 GB, 3.35 TB/s)"),
    DevicePeak("H200", "NVIDIA H200 SXM", 989e12, 141 * GB, 4.8e12,
               "NVIDIA H200 Tensor Core GPU product page (989 TFLOPS bf16 dense, 141 GB, 4.8 TB/s)"),
    DevicePeak("B200", "NVIDIA B200 (HGX)", 2.25e15, 180 * GB, 7.7e12,
               "NVIDIA HGX B200 specifications, per GPU (2.25 PFLOPS bf16 dense, 180 GB, 7.7 TB/s)"),
    DevicePeak("A100-SXM4-40GB", "NVIDIA A100 40GB SXM", 312e12, 40 * GB, 1.555e12,
               "NVIDIA A100 Tensor Core GPU datasheet (312 TFLOPS bf16 dense, 40 GB HBM2, 1,555 GB/s)"),
    DevicePeak("A100-PCIE-40GB", "NVIDIA A100 40GB PCIe", 312e12, 40 * GB, 1.555e12,
               "NVIDIA A100 Tensor Core GPU datasheet (312 TFLOPS bf16 dense, 40 GB HBM2, 1,555 GB/s)"),
    DevicePeak("A100 80GB PCIe", "NVIDIA A100 80GB PCIe", 312e12, 80 * GB, 1.935e12,
               "NVIDIA A100 Tensor Core GPU datasheet (312 TFLOPS bf16 dense, 80 GB HBM2e, 1,935 GB/s)"),
    DevicePeak("A100", "NVIDIA A100 80GB SXM", 312e12, 80 * GB, 2.039e12,
               "NVIDIA A100 Tensor Core GPU datasheet (312 TFLOPS bf16 dense, 80 GB HBM2e, 2,039 GB/s)"),
    # The paper's GPUs (stage I on 64, stage II on 256): the A100's compute and memory, NVLink cut to 400 GB/s.
    DevicePeak("A800 80GB PCIe", "NVIDIA A800 80GB PCIe", 312e12, 80 * GB, 1.935e12,
               "NVIDIA A800 Tensor Core GPU datasheet (312 TFLOPS bf16 dense, 80 GB HBM2e, 1,935 GB/s)"),
    DevicePeak("A800", "NVIDIA A800 80GB SXM", 312e12, 80 * GB, 2.039e12,
               "NVIDIA A800 Tensor Core GPU datasheet (SXM: 312 TFLOPS bf16 dense, 80 GB HBM2e, 2,039 GB/s)"),
    DevicePeak("TPU v6 lite", "TPU v6e (Trillium)", 918e12, 32 * GIB, 1.64e12,
               "Google Cloud TPU v6e documentation (918 TFLOPS bf16, 32 GiB HBM, 1,640 GB/s per chip)"),
    DevicePeak("TPU v6e", "TPU v6e (Trillium)", 918e12, 32 * GIB, 1.64e12,
               "Google Cloud TPU v6e documentation (918 TFLOPS bf16, 32 GiB HBM, 1,640 GB/s per chip)"),
    DevicePeak("TPU v5 lite", "TPU v5e", 197e12, 16 * GIB, 819e9,
               "Google Cloud TPU v5e documentation (197 TFLOPS bf16, 16 GiB HBM2, 819 GB/s per chip)"),
    DevicePeak("TPU v5e", "TPU v5e", 197e12, 16 * GIB, 819e9,
               "Google Cloud TPU v5e documentation (197 TFLOPS bf16, 16 GiB HBM2, 819 GB/s per chip)"),
    DevicePeak("TPU v5p", "TPU v5p", 459e12, 95 * GIB, 2.765e12,
               "Google Cloud TPU v5p documentation (459 TFLOPS bf16, 95 GiB HBM2e, 2,765 GB/s per chip)"),
    DevicePeak("TPU v5", "TPU v5p", 459e12, 95 * GIB, 2.765e12,
               "Google Cloud TPU v5p documentation (459 TFLOPS bf16, 95 GiB HBM2e, 2,765 GB/s per chip)"),
    DevicePeak("TPU v4", "TPU v4", 275e12, 32 * GIB, 1.2e12,
               "Google Cloud TPU v4 documentation (275 TFLOPS bf16, 32 GiB HBM2, 1,200 GB/s per chip)",
               per_device_divisor=2),
)  # fmt: skip


def device_peak(device_kind: str) -> DevicePeak | None:
    """The table's row for a JAX ``device_kind`` (first match wins), or None (CPUs, unknown parts)."""
    kind = device_kind.lower()
    for row in DEVICE_PEAKS:
        if row.match.lower() in kind:
            return row
    return None


def measure_matmul_peak(n: int = 2048, repeats: int = 5, devices: list | None = None) -> float:
    """The best float32 [n, n] @ [n, n] rate (FLOP/s, 2·n³ per product) over ``devices`` together.

    ``devices`` (default: this process's local devices): with several, the rows of one operand are
    split over them, so forced CPU devices sharing the same cores measure the machine's peak (one
    device alone gets only its share of the threads).
    """
    import jax
    import numpy as np

    devices = list(jax.local_devices() if devices is None else devices)
    # Host operands placed on ``devices`` only: under a multi-process run's global mesh a jax.random
    # array would span every process's devices.
    rng = np.random.default_rng(0)
    a, b = (rng.standard_normal((n, n), dtype=np.float32) for _ in range(2))
    mesh = jax.sharding.Mesh(np.asarray(devices), ("d",))
    rows = jax.sharding.PartitionSpec("d" if n % len(devices) == 0 else None, None)
    a = jax.device_put(a, jax.sharding.NamedSharding(mesh, rows))
    b = jax.device_put(b, jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec()))
    with jax.set_mesh(mesh):  # this mesh, not a run's global one around it
        matmul = jax.jit(lambda x, y: x @ y)
        matmul(a, b).block_until_ready()
        best = float("inf")
        for _ in range(repeats):
            t0 = time.perf_counter()
            matmul(a, b).block_until_ready()
            best = min(best, time.perf_counter() - t0)
    return 2 * n**3 / best


@dataclasses.dataclass(frozen=True)
class PeakPerDevice:
    """The FLOP/s one device can do at best, and where the figure comes from (for MFU / HFU)."""

    flops_per_s: float | None  # None: an accelerator the table does not know
    source: str


TRAINER_PEAK_PRODUCTS = 20  # ~1.8 s of products: one reading must outlast this VM's slow phases
# A CPU's float32 matmul peak in FLOP/s, given instead of measured at every trainer start (~2 s of
# matmuls on both cores): for a machine already measured (e.g. by `python -m benchmarks.train`), and
# for the test suite, whose ~20 training processes would each measure it again.
CPU_PEAK_ENV = "SATO_CPU_PEAK_FLOPS"


def given_cpu_peak() -> float | None:
    """``$SATO_CPU_PEAK_FLOPS`` as FLOP/s, or None when unset; ValueError names a bad value."""
    text = os.environ.get(CPU_PEAK_ENV, "").strip()
    if not text:
        return None
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not value > 0 or value == float("inf"):
        raise ValueError(f"{CPU_PEAK_ENV}={text!r}: expected a positive number of FLOP/s, e.g. 2e11")
    return value


@functools.lru_cache(maxsize=4)
def _measured_cpu_peak(device_count: int) -> float:
    """The machine's float32 matmul peak, measured once per process (cached): the best of
    ``TRAINER_PEAK_PRODUCTS`` products. Back-to-back best-of-5 readings on the idle 2-core VM ranged
    124–185 GFLOP/s (slow phases last longer than five products); best-of-20 read 176–185."""
    return measure_matmul_peak(repeats=TRAINER_PEAK_PRODUCTS)


def peak_per_device(device_kind: str, platform: str, local_device_count: int) -> PeakPerDevice:
    """A device's peak: the table's dense bf16 figure (per device as JAX enumerates them), or on a
    CPU the float32 matmul peak measured the way ``python -m benchmarks.train`` does, once per
    process, shared by this process's ``local_device_count`` devices (they share the cores)."""
    if platform == "cpu":
        given = given_cpu_peak()
        if given is not None:
            return PeakPerDevice(
                given / local_device_count, f"{CPU_PEAK_ENV} / {local_device_count} local devices"
            )
        machine = _measured_cpu_peak(local_device_count)
        return PeakPerDevice(
            machine / local_device_count,
            f"measured float32 2048² matmul peak of this process / {local_device_count} local devices",
        )
    row = device_peak(device_kind)
    if row is None:
        return PeakPerDevice(None, f"device kind {device_kind!r} is not in the peak table")
    return PeakPerDevice(row.bf16_flops_per_s / row.per_device_divisor, row.source)
