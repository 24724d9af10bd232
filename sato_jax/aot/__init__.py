"""Ahead-of-time compilation of the trainer's and the sampler's programs for a device set that
need not be present: forced CPU devices, or a TPU topology built by libtpu on a CPU host.

``topology`` builds the devices, ``programs`` lowers the train step, the sampler's prefill and its
one-token decode steps from abstract shapes, ``analysis`` reads a compiled program's memory, cost
and attention kernel. ``python -m sato_jax.plan`` is the command line (a top-level package: it
builds on training and sampling).
"""
