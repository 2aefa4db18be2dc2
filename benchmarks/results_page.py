"""The benchmarks' results page: each benchmark writes its own block into docs/benchmarks/results.md.

A benchmark run with ``--record`` prints as usual and then replaces its block in the page
with what it printed, the date, the machine and the command line::

    from results_page import add_record_option, recording

    add_record_option(parser)                 # --record
    with recording("bench_core", args.record):
        ...                                   # everything printed here goes into the block

A block sits between two comment lines, ``<!-- results: NAME -->`` and
``<!-- end results: NAME sha256=... -->``; the hash covers what is between them, so a figure
edited by hand fails ``tests/test_docs.py`` (run the benchmark again instead). A benchmark whose
block is not in the page yet gets a new section at the end (``## NAME``), to be moved and
described by hand once (text outside the blocks is the page's own).
"""

from __future__ import annotations

import contextlib
import datetime
import fcntl
import hashlib
import io
import os
import platform
import re
import shlex
import sys
import tempfile
from pathlib import Path
from typing import Iterator

ROOT = Path(__file__).resolve().parents[1]
PAGE = ROOT / "docs" / "benchmarks" / "results.md"
_BLOCK = re.compile(r"<!-- results: (?P<name>[\w.-]+) -->\n(?P<body>.*?)"
                    r"<!-- end results: (?P=name) sha256=(?P<sha>[0-9a-f]{12}) -->", re.S)


def add_record_option(parser) -> None:  # an argparse parser
    parser.add_argument("--record", action="store_true",
                        help=f"also write what this run prints into its block of "
                             f"{PAGE.relative_to(ROOT)}, with the date and the machine")


def machine() -> str:
    """The machine a figure was measured on, in one line (what a reader needs to weigh it)."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = ""
    try:
        kb = int(next(ln for ln in Path("/proc/meminfo").read_text().splitlines()
                      if ln.startswith("MemTotal")).split()[1])
        mem = f", {kb / 2**20:.0f} GiB"
    except (OSError, StopIteration, ValueError):
        pass
    load = f", load average {os.getloadavg()[0]:.1f}" if hasattr(os, "getloadavg") else ""
    return (f"{cpu}, {os.cpu_count()} cores{mem}, {platform.system()} {platform.release()}, "
            f"Python {platform.python_version()}{load}")


def digest(body: str) -> str:
    return hashlib.sha256(body.encode("utf-8")).hexdigest()[:12]


def block(name: str, text: str, command: str, when: datetime.datetime | None = None,
          where: str | None = None) -> str:
    when = when or datetime.datetime.now(datetime.timezone.utc)
    body = (f"Recorded {when:%Y-%m-%d %H:%M} UTC on {where or machine()}, by `{command}`:\n\n"
            "```text\n" + text.rstrip("\n") + "\n```\n")
    return f"<!-- results: {name} -->\n{body}<!-- end results: {name} sha256={digest(body)} -->"


def blocks(page_text: str) -> dict[str, tuple[str, str]]:
    """Every block of a page: name -> (body, hash written beside it)."""
    return {m["name"]: (m["body"], m["sha"]) for m in _BLOCK.finditer(page_text)}


def write(name: str, text: str, command: str, page: Path = PAGE) -> None:
    """Replace (or add) the block ``name`` of ``page``: whole, atomically, one writer at a time."""
    if not re.fullmatch(r"[\w.-]+", name):
        raise ValueError(f"results block name {name!r}: letters, digits, '_', '.', '-' only")
    new = block(name, text, command)
    fd = os.open(page.parent, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)  # two benchmarks recording at once: one after the other
        old = page.read_text(encoding="utf-8") if page.exists() else "# Benchmark results\n"
        found = [m for m in _BLOCK.finditer(old) if m["name"] == name]
        if found:
            m = found[0]
            out = old[:m.start()] + new + old[m.end():]
        else:
            out = old.rstrip("\n") + f"\n\n## {name}\n\n{new}\n"
        tmp = tempfile.NamedTemporaryFile("w", encoding="utf-8", dir=page.parent, prefix=".results-",
                                          suffix=".tmp", delete=False)
        try:
            with tmp:
                tmp.write(out)
                tmp.flush()
                os.fsync(tmp.fileno())
            os.chmod(tmp.name, 0o644)
            os.replace(tmp.name, page)
        except BaseException:
            with contextlib.suppress(OSError):
                os.unlink(tmp.name)
            raise
    finally:
        os.close(fd)


class _Tee(io.TextIOBase):
    def __init__(self, out) -> None:
        self.out, self.buf = out, io.StringIO()

    def write(self, s: str) -> int:
        self.buf.write(s)
        return self.out.write(s)

    def flush(self) -> None:
        self.out.flush()


@contextlib.contextmanager
def recording(name: str, record: bool, page: Path = PAGE) -> Iterator[None]:
    """Print as usual; with ``record``, write what was printed into the page's block at the end.

    Nothing is written when the body raises (an interrupted or failed run keeps the last block).
    """
    if not record:
        yield
        return
    tee = _Tee(sys.stdout)
    sys.stdout = tee
    try:
        yield
    finally:
        sys.stdout = tee.out
    command = "python " + shlex.join([os.path.relpath(sys.argv[0], ROOT)] + sys.argv[1:])
    write(name, tee.buf.getvalue(), command, page)
    print(f"recorded in {page.relative_to(ROOT) if page.is_relative_to(ROOT) else page} ({name})")


def main(entry, name: str, page: Path = PAGE) -> int:
    """Run a benchmark's ``main()``; with ``--record`` among its arguments, record what it printed.

    The block is written only when the benchmark returns 0.
    """
    if "--record" not in sys.argv[1:]:
        return int(entry() or 0)
    tee = _Tee(sys.stdout)
    sys.stdout = tee
    try:
        status = int(entry() or 0)
    finally:
        sys.stdout = tee.out
    if status == 0:
        command = "python " + shlex.join([os.path.relpath(sys.argv[0], ROOT)] + sys.argv[1:])
        write(name, tee.buf.getvalue(), command, page)
        print(f"recorded in {os.path.relpath(page, ROOT)} ({name})")
    else:
        print(f"not recorded: the run exited {status}", file=sys.stderr)
    return status
