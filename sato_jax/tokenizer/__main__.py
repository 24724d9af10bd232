"""Entry point: python -m sato_jax.tokenizer (see sato_jax.tokenizer.cli)."""

import sys

from sato_jax.tokenizer.cli import main

if __name__ == "__main__":
    sys.exit(main())
