"""sato_jax: JAX/Flax reimplementation of SATO ("Strips as Tokens", ACM TOG 2026).

Layers (imports only go down; tests/test_layering.py checks it): config_schema → mesh → tokenizer →
data → model → config → training → sampling → eval → train / generate / evaluate / render / plan.
"""

import glob
import importlib.util
import os
import sys

__version__ = "0.1.0"

_GOOGLE_PCI_VENDOR = "0x1ae0"  # TPU chips sit on the PCI bus under Google's vendor id
_NVIDIA_DEVICE_NODES = ("/dev/nvidia0", "/dev/nvidiactl", "/dev/dxg")  # the nodes JAX looks for


def _machine_has_tpu_or_gpu() -> bool:
    """Whether this machine shows a Google PCI device (a TPU chip) or an NVIDIA GPU device node."""
    for vendor_path in glob.glob("/sys/bus/pci/devices/*/vendor"):
        try:
            with open(vendor_path) as f:
                if f.read().strip() == _GOOGLE_PCI_VENDOR:
                    return True
        except OSError:
            continue
    return any(os.path.exists(node) for node in _NVIDIA_DEVICE_NODES)


def skip_absent_tpu() -> None:
    """With libtpu installed (requirements-tpu.txt, for ``python -m sato_jax.plan --topology``),
    JAX tries the TPU backend first on every machine; where there is no TPU chip, libtpu's start-up
    writes warnings to stderr (fd 2, past Python) and takes /tmp/libtpu_lockfile, then JAX falls
    back to CPU. JAX already skips CUDA when no GPU is visible; this skips TPU the same way: when
    nothing chose the platforms (no ``JAX_PLATFORMS``) and the machine shows neither a TPU chip nor
    an NVIDIA GPU, the platform is ``cpu`` — what JAX would pick anyway, minus libtpu's noise.
    Building a TPU topology to compile for (``jax.experimental.topologies``) still loads libtpu."""
    if "JAX_PLATFORMS" in os.environ or importlib.util.find_spec("libtpu") is None:
        return
    if _machine_has_tpu_or_gpu():
        return
    os.environ["JAX_PLATFORMS"] = "cpu"  # read by JAX at import, and inherited by subprocesses
    if "jax" in sys.modules:  # imported before us: its config already read the environment
        import jax

        if jax.config.jax_platforms is None:
            jax.config.update("jax_platforms", "cpu")


skip_absent_tpu()
