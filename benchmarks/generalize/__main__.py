"""``python -m benchmarks.generalize``: see the package docstring."""

import sys

from benchmarks.generalize.cli import main

sys.exit(main())
