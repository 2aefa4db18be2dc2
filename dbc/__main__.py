"""``python -m dyrac.dbc [FILE.dbc]``: print the protocol identity of a DBC (see :mod:`.identity`)."""

from __future__ import annotations

import sys

from .codec import DbcError
from .identity import identity_of
from .protocol import load_protocol


def main(argv: list[str] | None = None) -> int:
    """Print the identity of a DBC (the shipped one by default): ``major minor 0xHASH``."""
    args = sys.argv[1:] if argv is None else argv
    try:
        ident = identity_of(load_protocol(args[0] if args else None))
    except DbcError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{ident.major} {ident.minor} 0x{ident.dbc_hash:08x}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
