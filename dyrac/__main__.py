"""``python -m dyrac``: the ``dyrac`` command."""

import sys

from dyrac.cli.main import main

if __name__ == "__main__":
    sys.exit(main())
