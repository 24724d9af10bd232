"""The accelerator peak table: device kinds as JAX names them → the right row."""

from __future__ import annotations

import pytest

from sato_jax.training.device_peaks import DEVICE_PEAKS, device_peak


@pytest.mark.parametrize(
    ("device_kind", "name"),
    [
        ("NVIDIA H100 80GB HBM3", "NVIDIA H100 SXM"),
        ("NVIDIA H100 PCIe", "NVIDIA H100 PCIe"),
        ("NVIDIA H200", "NVIDIA H200 SXM"),
        ("NVIDIA B200", "NVIDIA B200 (HGX)"),
        ("NVIDIA A100-SXM4-40GB", "NVIDIA A100 40GB SXM"),
        ("NVIDIA A100-SXM4-80GB", "NVIDIA A100 80GB SXM"),
        ("NVIDIA A100-PCIE-40GB", "NVIDIA A100 40GB PCIe"),
        ("NVIDIA A100 80GB PCIe", "NVIDIA A100 80GB PCIe"),
        ("NVIDIA A800-SXM4-80GB", "NVIDIA A800 80GB SXM"),  # the paper's GPUs
        ("NVIDIA A800 80GB PCIe", "NVIDIA A800 80GB PCIe"),
        ("TPU v4", "TPU v4"),
        ("TPU v5 lite", "TPU v5e"),
        ("TPU v5", "TPU v5p"),
        ("TPU v5p", "TPU v5p"),
        ("TPU v6 lite", "TPU v6e (Trillium)"),
    ],
)
def test_each_device_kind_finds_its_own_row_not_a_shorter_prefix(device_kind, name):
    assert device_peak(device_kind).name == name


def test_unknown_parts_and_cpus_have_no_row():
    assert device_peak("cpu") is None
    assert device_peak("Some Future Accelerator") is None


def test_every_row_has_positive_peaks_and_a_source():
    for row in DEVICE_PEAKS:
        assert row.bf16_flops_per_s > 1e13 and row.hbm_bytes > 1e10 and row.hbm_bytes_per_s > 1e11, row
        assert row.source and row.per_device_divisor >= 1


def test_the_cpu_peak_is_measured_unless_given_and_a_bad_given_value_is_named(monkeypatch):
    from sato_jax.training import device_peaks

    monkeypatch.delenv(device_peaks.CPU_PEAK_ENV, raising=False)
    measured = device_peaks.peak_per_device("cpu", "cpu", 2)
    assert measured.flops_per_s > 1e9 and measured.source.startswith("measured float32 2048² matmul peak")
    monkeypatch.setenv(device_peaks.CPU_PEAK_ENV, "3e11")
    given = device_peaks.peak_per_device("cpu", "cpu", 2)
    assert given.flops_per_s == 1.5e11 and given.source == "SATO_CPU_PEAK_FLOPS / 2 local devices"
    for bad in ("fast", "0", "-1", "inf"):
        monkeypatch.setenv(device_peaks.CPU_PEAK_ENV, bad)
        with pytest.raises(ValueError, match=f"SATO_CPU_PEAK_FLOPS='{bad}': expected a positive number"):
            device_peaks.peak_per_device("cpu", "cpu", 1)
