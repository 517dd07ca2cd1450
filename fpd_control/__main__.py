"""``python -m fpd_control {paper,lattice} ...``: see :mod:`fpd_control.cli`."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
