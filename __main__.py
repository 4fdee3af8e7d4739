"""``python -m facedisk``: the same as the ``facedisk`` console script."""

import sys

from facedisk.cli import main

if __name__ == "__main__":
    sys.exit(main())
