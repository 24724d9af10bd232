"""Training data: procedural and parametric meshes, record shards, filters and the grain pipeline
(no jax/grain imports here). The mesh type, mesh files and surface sampling live one layer down, in
`sato_jax.mesh`."""
