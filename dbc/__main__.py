"""``python -m dyrac.dbc [FILE.dbc]``: print the protocol identity of a DBC (see :mod:`.identity`)."""

import sys

from .identity import main

sys.exit(main())
