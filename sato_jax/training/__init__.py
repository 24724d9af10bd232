"""Training: sharding, optimizer, checkpoints, the train loop (CLI: ``python -m sato_jax.train``)."""
