"""TPU topologies on a CPU host: libtpu's compile-only devices of ``v5e:4x4`` & co.

``jax.experimental.topologies.get_topology_desc(platform="tpu", topology_name=NAME)`` asks libtpu
for the devices of a TPU slice that is not attached; programs compile for them with XLA:TPU (no
TPU is needed, nothing can run). libtpu writes several start-up lines to stderr (fd 2, below
Python) while it builds one, even with ``JAX_PLATFORMS=cpu``: :func:`quiet_fd2` keeps them out of
our output. Where another process already loaded libtpu (its lockfile taken), this one may load it
too: a compile-only topology never touches a chip (``ALLOW_MULTIPLE_LIBTPU_LOAD``).
"""

from __future__ import annotations

import contextlib
import os
import sys

# Names tried on this host with libtpu 0.0.42.1 (``--list-topologies`` builds each to show which load).
CANDIDATE_TOPOLOGIES = (
    "v4:2x2x1", "v4:2x2x2", "v4:2x2x4", "v4:4x4x4",
    "v5e:1x1", "v5e:2x2", "v5e:2x4", "v5e:4x4", "v5e:4x8", "v5e:8x8", "v5e:8x16", "v5e:16x16",
    "v5p:2x2x1", "v5p:2x2x2", "v5p:2x2x4", "v5p:4x4x4", "v5p:4x4x8",
    "v6e:1x1", "v6e:2x2", "v6e:2x4", "v6e:4x4", "v6e:8x8", "v6e:16x16",
)  # fmt: skip


class TopologyError(ValueError):
    """A topology name libtpu does not build (one line: the caller prints it and exits 2)."""


@contextlib.contextmanager
def quiet_fd2():
    """Send file descriptor 2 to /dev/null for the block (libtpu's C++ logging bypasses sys.stderr)."""
    sys.stderr.flush()
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        sys.stderr.flush()
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


def topology_devices(name: str) -> list:
    """The compile-only devices of TPU topology ``name`` (e.g. ``"v5e:2x2"``), in libtpu's order.

    v4 topologies enumerate one device per TensorCore (v4:2x2x1 → 8 devices); a single-chip
    topology (``v5e:1x1``) needs one chip per host (``chips_per_host_bounds=(1, 1, 1)``).
    Raises :class:`TopologyError` (one line) when libtpu is missing or rejects the name.
    """
    import importlib.util

    if importlib.util.find_spec("libtpu") is None:
        raise TopologyError("libtpu is not installed: pip install -r requirements-tpu.txt")
    from jax.experimental import topologies

    os.environ.setdefault("ALLOW_MULTIPLE_LIBTPU_LOAD", "1")
    bounds = name.rpartition(":")[2].split("x")
    kwargs = {"chips_per_host_bounds": (1, 1, 1)} if set(bounds) == {"1"} else {}
    try:
        with quiet_fd2():
            return list(topologies.get_topology_desc(platform="tpu", topology_name=name, **kwargs).devices)
    except Exception as err:  # libtpu raises JaxRuntimeError / ValueError with multi-line texts
        first = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise TopologyError(f"TPU topology {name!r} does not build: {first}") from None


def buildable_topologies() -> list[tuple[str, int, str]]:
    """``(name, devices, device kind)`` of every candidate name that libtpu builds here."""
    out = []
    for name in CANDIDATE_TOPOLOGIES:
        try:
            devices = topology_devices(name)
        except TopologyError:
            continue
        out.append((name, len(devices), devices[0].device_kind))
    return out
