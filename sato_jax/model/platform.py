"""Which platform a program is being built for: the devices of the mesh it is traced under.

The attention kernel (``attention.resolve_impl``) and splash's interpret switch depend on where the
program will run, which is not always the process's default backend: ``python -m sato_jax.plan
--topology v5e:4x4`` traces on a CPU host for a TPU mesh. JAX carries the mesh's device kind into
every trace (``AbstractMesh.abstract_device``), so this reads it there.
"""

from __future__ import annotations

import jax


def compile_platform() -> str:
    """ "tpu" / "gpu" / "cpu" ...: the platform of the mesh set by ``jax.set_mesh`` (inside a trace
    too); without a mesh, the default device's, which is where jit places an unsharded program."""
    mesh = jax.sharding.get_abstract_mesh()
    device = None if mesh.empty else mesh.abstract_device
    if device is not None and device.platform:
        return device.platform
    return jax.devices()[0].platform
