"""Output paths, checked before a run starts, and files written whole.

Every command with output options declares them as :class:`Output` values
and calls :func:`check_outputs` before it does any work. Refused, as one
line (exit 2):

* a folder where a file is asked for (or a file where a folder is), a
  missing parent folder, a place that cannot be written;
* a path that is an input of the same run (configuration, DBC, protocol,
  log, the shipped defaults) or another output of it;
* an existing non-empty file that is not a previous output of the same kind
  (a trace CSV only overwrites a file starting with the trace header, a
  frame log one in the same format, a recording an ``.rrd``...), unless
  ``force`` (``--force``). A study folder is resumed only if it holds a
  study; an existing folder holding anything else needs ``--force``.

Files produced at the end of a run are written through :func:`atomic_path`
(or :func:`atomic_folder` for a set of files): into a temporary file in the
same folder, then renamed over the final name, so an interrupt or a kill
never leaves half a file under the final name.
"""

from __future__ import annotations

import argparse
import os
import secrets
import shutil
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, Sequence

from .common import UsageError

#: the first bytes of each frame-log format python-can writes
_LOG_MAGIC: dict[str, Callable[[bytes], bool]] = {
    ".blf": lambda b: b.startswith(b"LOGG"),
    ".asc": lambda b: b.lstrip().lower().startswith((b"date", b"base", b"begin")),
    ".log": lambda b: b.startswith(b"("),
    ".csv": lambda b: b.startswith(b"timestamp,arbitration_id"),
    ".trc": lambda b: b.startswith(b";"),
    ".mf4": lambda b: b.startswith(b"MDF "),
    ".gz": lambda b: b.startswith(b"\x1f\x8b"),  # .log.gz, .asc.gz
}


def _trace_header(b: bytes) -> bool:
    from dyrac.loop.trace import COLUMNS

    return b.startswith(",".join(COLUMNS[:3]).encode())


#: recognisers of a previous output of each kind, from the file's first bytes
KINDS: dict[str, Callable[[Path, bytes], bool]] = {
    "trace": lambda p, b: _trace_header(b),
    "log": lambda p, b: _LOG_MAGIC.get(p.suffix.lower(), lambda _: False)(b),
    "rrd": lambda p, b: b.startswith(b"RRF"),
    "png": lambda p, b: b.startswith(b"\x89PNG"),
    "bode": lambda p, b: b.startswith(b"f_hz,"),
    "schema": lambda p, b: b.startswith(b'{\n  "$schema": "https://specs.frictionlessdata.io/'),
}
#: folder kinds: what a previous output folder of the kind holds
FOLDER_KINDS: dict[str, Callable[[Path], bool]] = {
    "study": lambda d: (d / "study.json").is_file(),
    "sysid": lambda d: all(p.name in ("bode.png", "bode.csv") or p.name.startswith(".")
                           for p in d.iterdir()),
    "analysis": lambda d: (d / "tables.md").is_file() or (d / "tables.csv").is_file(),
    "recordings": lambda d: all(p.suffix == ".rrd" for p in d.iterdir()),
}

_KIND_NAMES = {"trace": "a trace (a CSV starting with the trace header)", "log": "a frame log",
               "rrd": "a Rerun recording", "png": "a PNG image", "bode": "a bode.csv",
               "schema": "a trace's schema (a Frictionless Table Schema)",
               "study": "a study folder (no study.json)", "sysid": "a sysid folder",
               "analysis": "an analysis folder", "recordings": "a folder of recordings"}


@dataclass(frozen=True)
class Output:
    """One output of a run: the option naming it, its path and its kind (:data:`KINDS`)."""

    option: str
    path: str | Path
    kind: str
    folder: bool = False


def check_run_outputs(args: argparse.Namespace, cfg: dict) -> None:
    """``dyrac sim``/``dyrac run``: --trace, --log and --rrd against the run's inputs."""
    from dyrac.dbc.protocol import DEFAULT_DBC

    from dyrac.loop.trace import schema_path

    trace = getattr(args, "trace", None)
    check_outputs([Output("--trace", trace, "trace"),
                   Output("--trace (its schema)", schema_path(trace) if trace and Path(trace).name else None,
                          "schema"),
                   Output("--log", getattr(args, "log", None), "log"),
                   Output("--rrd", getattr(args, "rrd", None), "rrd")],
                  [("configuration", getattr(args, "config", None)),
                   ("DBC", cfg["bus"]["dbc"] or DEFAULT_DBC)], bool(getattr(args, "force", False)))


def add_force(p: argparse.ArgumentParser) -> None:
    """The ``--force`` option: overwrite existing files that are not outputs of this kind."""
    p.add_argument("--force", action="store_true",
                   help="overwrite existing files that are not previous outputs of the same kind")


def _same(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return os.path.abspath(a) == os.path.abspath(b)


def _writable_folder(d: Path) -> bool:
    """Whether a file can be created in folder ``d`` (tried: a permission check lies to root)."""
    try:
        fd, name = tempfile.mkstemp(prefix=".dyrac-probe-", dir=d)
    except OSError:
        return False
    os.close(fd)
    os.unlink(name)
    return True


def _head(p: Path, n: int = 64) -> bytes | None:
    try:
        with p.open("rb") as f:
            return f.read(n)
    except OSError:
        return None


def check_outputs(outputs: Sequence[Output], inputs: Sequence[tuple[str, str | Path | None]] = (),
                  force: bool = False) -> None:
    """Refuse (:class:`UsageError`, one line) outputs that would fail or destroy something.

    :param inputs: (what, path) of every file the run reads, e.g.
        ``("configuration", args.config)``; None paths are skipped.
    :param force: overwrite existing files of another kind.
    """
    from dyrac.harness.config import DEFAULTS_PATH

    ins = [(what, Path(p)) for what, p in inputs if p]
    ins.append(("shipped configuration", DEFAULTS_PATH))
    seen: list[Output] = []
    for out in outputs:
        if out.path is None or out.path == "":
            continue
        p = Path(out.path)
        opt = out.option
        for what, q in ins:
            if _same(p, q):
                raise UsageError(f"{opt}: {p} is the {what} of this run; choose another path")
        for other in seen:
            if _same(p, Path(other.path)):
                raise UsageError(f"{other.option} and {opt} both name {p}; give each its own path")
        seen.append(out)
        if out.folder:
            _check_folder(out, p, force)
        else:
            _check_file(out, p, force)


def _check_file(out: Output, p: Path, force: bool) -> None:
    opt = out.option
    if p.is_dir():
        raise UsageError(f"{opt}: {p} is a folder; give a file name")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.exists():
        raise UsageError(f"{opt}: folder {parent} does not exist")
    if not parent.is_dir():
        raise UsageError(f"{opt}: {parent} is not a folder")
    if p.exists() and not p.is_file():
        raise UsageError(f"{opt}: {p} is not a regular file")
    if not _writable_folder(parent):
        raise UsageError(f"{opt}: cannot write in {parent}")
    if p.exists():
        head = _head(p)
        if head is None:
            raise UsageError(f"{opt}: {p} cannot be read")
        if head and not force and not KINDS[out.kind](p, head):
            raise UsageError(f"{opt}: {p} exists and is not {_KIND_NAMES[out.kind]}; "
                             "use --force to overwrite it")


def _check_folder(out: Output, p: Path, force: bool) -> None:
    opt = out.option
    if p.exists() and not p.is_dir():
        raise UsageError(f"{opt}: {p} is a file, not a folder")
    if p.is_dir():
        if not _writable_folder(p):
            raise UsageError(f"{opt}: cannot write in {p}")
        if not force and any(p.iterdir()) and not FOLDER_KINDS[out.kind](p):
            raise UsageError(f"{opt}: {p} holds other files and is not {_KIND_NAMES[out.kind]}; "
                             "use --force to write into it")
        return
    anc = p.parent if str(p.parent) else Path(".")
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise UsageError(f"{opt}: {anc} is not a folder")
    if not _writable_folder(anc):
        raise UsageError(f"{opt}: cannot create {p} (cannot write in {anc})")


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """A temporary path beside ``path`` (same suffix) renamed to ``path`` on success.

    Write the file to the yielded path; on leaving the ``with`` block without
    an exception it is synced and renamed over ``path``; otherwise removed.
    """
    final = Path(path)
    # a name only: the writer creates the file, so it gets the mode every other output gets
    # (0666 less the umask; a file made by mkstemp would keep 0600 through the rename)
    tmp = (final.parent if str(final.parent) else Path(".")) / \
        f".{final.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp{final.suffix}"
    try:
        yield tmp
        with tmp.open("rb") as f:
            os.fsync(f.fileno())
        os.replace(tmp, final)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextmanager
def atomic_folder(folder: str | Path) -> Iterator[Path]:
    """A temporary folder whose files are renamed into ``folder`` (created) on success.

    Each file lands whole (one rename each); a file not written this time is
    left as it was.
    """
    final = Path(folder)
    final.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=final))
    try:
        yield tmp
        for src in sorted(tmp.rglob("*")):
            if src.is_file():
                dst = final / src.relative_to(tmp)
                dst.parent.mkdir(parents=True, exist_ok=True)
                with src.open("rb") as f:
                    os.fsync(f.fileno())
                os.replace(src, dst)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


__all__ = ["FOLDER_KINDS", "KINDS", "Output", "add_force", "check_run_outputs", "atomic_folder", "atomic_path", "check_outputs"]
