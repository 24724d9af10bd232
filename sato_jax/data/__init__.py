"""Training data: procedural meshes, record shards, filters, surface sampling and the grain pipeline
(no jax/grain imports here). The mesh type and mesh files live one layer down, in `sato_jax.mesh`."""
