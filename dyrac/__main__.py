"""``python -m dyrac``: the ``dyrac`` command."""

import sys

try:
    from dyrac.cli.main import main
except Exception as exc:  # a broken installation: one line, as every other error (status 70)
    print(f"dyrac: internal error: cannot start: {type(exc).__name__}: {exc}", file=sys.stderr)
    sys.exit(70)

if __name__ == "__main__":
    sys.exit(main())
