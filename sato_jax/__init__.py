"""sato_jax: JAX/Flax reimplementation of SATO ("Strips as Tokens", ACM TOG 2026).

Layers (imports only go down; tests/test_layering.py checks it): config_schema → mesh → tokenizer →
data → model → config → training → sampling → eval → train / generate / evaluate / render.
"""

__version__ = "0.1.0"
