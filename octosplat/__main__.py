"""``python -m octosplat``: the same command line as the ``octosplat`` console script."""

import sys

from octosplat.cli import main

if __name__ == "__main__":
    sys.exit(main())
