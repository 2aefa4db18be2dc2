"""dyrac-bench: the CAN-bus interface and firmware-in-the-loop harness of the Dyrac teleoperation bench."""

__version__ = "0.1.0"  #: the distribution's version (pyproject.toml takes it from here)

from dyrac import _mf4

try:
    _mf4.install()  # python-can's asammdf chain only when an .mf4 file is opened
except Exception:  # pragma: no cover (an import hook that cannot be set: .mf4 loads at import, slower)
    pass
