"""Reading an input file whole, bounded: the rule every layer reads its inputs by.

It lives in the lowest layer so that the protocol's own reader (the DBC,
:mod:`dyrac.dbc.protocol`) and every layer above it (configurations, fits,
study protocols, logs: :mod:`dyrac.hal.files` re-exports it) refuse the
same inputs with the same lines.
"""

from __future__ import annotations

import os
import stat
from pathlib import Path

#: the largest input file read whole (a configuration, a protocol, a fit, a DBC: a few kB each)
INPUT_LIMIT = 4 << 20


class InputError(ValueError):
    """An input file that is not a regular file of bounded size (one line, exit status 2)."""


def read_input(path: str | Path, kind: str, limit: int = INPUT_LIMIT) -> bytes:
    """The bytes of an input file the tool reads whole: a regular file of at most ``limit`` bytes.

    Refused as one line (:class:`InputError`): a missing file, a FIFO or a
    device (opened without blocking, so a FIFO with no writer never hangs
    the command, and ``/dev/zero`` is never read), a folder, a file over the
    limit.
    """
    p = Path(path)
    try:
        fd = os.open(p, os.O_RDONLY | os.O_NONBLOCK | os.O_CLOEXEC)
    except FileNotFoundError:
        raise InputError(f"{p}: no such {kind} file") from None
    except IsADirectoryError:
        raise InputError(f"{p}: is a folder, not a {kind} file") from None
    except OSError as exc:
        raise InputError(f"{p}: cannot read the {kind} file: {exc.strerror}") from None
    try:
        st = os.fstat(fd)
        if stat.S_ISDIR(st.st_mode):
            raise InputError(f"{p}: is a folder, not a {kind} file")
        if not stat.S_ISREG(st.st_mode):
            raise InputError(f"{p}: is not a regular file (a {kind} file is read whole; a pipe or a "
                             "device is not)")
        if st.st_size > limit:
            raise InputError(f"{p}: {st.st_size:,} bytes; a {kind} file is at most {limit:,}")
        with os.fdopen(os.dup(fd), "rb") as f:
            data = f.read(limit + 1)
    except OSError as exc:
        raise InputError(f"{p}: cannot read the {kind} file: {exc.strerror}") from None
    finally:
        os.close(fd)
    if len(data) > limit:
        raise InputError(f"{p}: more than {limit:,} bytes; a {kind} file is at most {limit:,}")
    return data


__all__ = ["INPUT_LIMIT", "InputError", "read_input"]
