"""``python -m dyrac.dbc [FILE.dbc]``: print the protocol identity of a DBC (see :mod:`.identity`).

``python -m dyrac.dbc --record`` writes the shipped DBC's identity record
(``dyrac.identity`` beside it) after the DBC or the envelope changed.
"""

from __future__ import annotations

import sys

from .codec import DbcError
from .identity import SHIPPED_RECORD, identity_of, record_text
from .protocol import load_protocol


def main(argv: list[str] | None = None) -> int:
    """Print the identity of a DBC (the shipped one by default): ``major minor 0xHASH``."""
    args = sys.argv[1:] if argv is None else argv
    if args == ["--record"]:
        try:
            text = record_text(identity_of(load_protocol()))
        except DbcError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        SHIPPED_RECORD.write_text(text)
        print(f"{SHIPPED_RECORD.name}: {text.splitlines()[-1]}")
        return 0
    try:
        ident = identity_of(load_protocol(args[0] if args else None))
    except DbcError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{ident.major} {ident.minor} 0x{ident.dbc_hash:08x}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
