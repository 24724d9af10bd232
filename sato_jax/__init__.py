"""sato_jax: JAX/Flax reimplementation of SATO ("Strips as Tokens", ACM TOG 2026).

Layout (data flows one way): tokenizer → data → model → train / generate / evaluate.
"""

__version__ = "0.1.0"
