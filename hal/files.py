"""The one door every file the tool writes goes through.

Every writer of the package (the trace, frame logs and their rotated parts,
JUnit reports, fits, sweeps, studies, figures and tables) names its outputs
as :class:`Output` values and has them judged by :func:`check_outputs`
before it writes anything. The same rules for all of them, refused as one
line (:class:`OutputError`):

* a folder where a file is asked for (or a file where a folder is), a
  missing parent folder, a place that cannot be written;
* a path that is an input of the same run (configuration, DBC, protocol,
  log, the shipped files) or another output of it;
* an existing non-empty file that is not a previous output of the same kind
  (:data:`KINDS`: a trace only overwrites a trace, a fit a fit...) unless
  ``force``; an existing folder holding anything but an output of its kind
  (:data:`FOLDER_KINDS`) unless ``force``.

Names made from input text (a protocol's condition names, a sweep's points)
become files through :func:`child`, which refuses anything that would leave
the output folder. Files produced at the end are written through
:func:`atomic_path` / :func:`atomic_folder` (a temporary file beside the
final one, synced, renamed over it); files streamed as a run goes are held
under an exclusive lock (:func:`exclusive`) so that a second writer is
refused instead of interleaving its rows, and a folder being written is
locked the same way.

A signal does not cut such a file in half: while the main thread is inside
:func:`atomic_path` / :func:`atomic_folder`, a signal handler that would
raise :class:`KeyboardInterrupt` calls :func:`raise_interrupt`, which holds
the interrupt until the file is whole (renamed into place) or removed, and
raises it then. The stop flag the handler sets is seen at once.

Kinds are registered by the layer that writes them (:func:`register`): the
trace by ``dyrac.loop.trace``, a fit by ``dyrac.experiment.runs.fit``...
"""

from __future__ import annotations

import fcntl
import os
import secrets
import shutil
import tempfile
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Iterator, Sequence

from dyrac.dbc.inputs import INPUT_LIMIT, InputError, read_input

from .interrupts import holding_interrupts as _whole


class OutputError(ValueError):
    """An output path that would fail or destroy something (one line, exit status 2)."""


class WriteError(OSError):
    """A write that failed while a run was writing (a full disk, an I/O error): the run stops."""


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

#: recognisers of a previous output of each kind, from the file's path and first bytes
KINDS: dict[str, Callable[[Path, bytes], bool]] = {
    "log": lambda p, b: _LOG_MAGIC.get(p.suffix.lower(), lambda _: False)(b),
    "rrd": lambda p, b: b.startswith(b"RRF"),
    "png": lambda p, b: b.startswith(b"\x89PNG"),
    "bode": lambda p, b: b.startswith(b"f_hz,"),
    "junit": lambda p, b: b.startswith(b"<?xml") and b"<testsuites" in b,
}
#: folder kinds: what a previous output folder of the kind holds
FOLDER_KINDS: dict[str, Callable[[Path], bool]] = {
    "study": lambda d: (d / "study.json").is_file(),
    "sweep": lambda d: (d / "sweep.json").is_file(),
    "sysid": lambda d: all(p.name in ("bode.png", "bode.csv") or p.name.startswith(".")
                           for p in d.iterdir()),
    "analysis": lambda d: (d / "tables.md").is_file() or (d / "tables.csv").is_file(),
    "recordings": lambda d: all(p.suffix == ".rrd" for p in d.iterdir()),
}
#: what each kind is, for the refusal's line
NAMES = {"log": "a frame log", "rrd": "a Rerun recording", "png": "a PNG image",
         "bode": "a bode.csv", "junit": "a JUnit report written by dyrac conformance",
         "study": "a study folder (no study.json)", "sweep": "a sweep folder (no sweep.json)",
         "sysid": "a sysid folder", "analysis": "an analysis folder",
         "recordings": "a folder of recordings"}


def register(kind: str, name: str, recognise: Callable[[Path, bytes], bool]) -> None:
    """A new file kind: ``recognise(path, first_bytes)`` says a file is a previous output of it."""
    KINDS[kind] = recognise
    NAMES[kind] = name


@dataclass(frozen=True)
class Output:
    """One output of a run: the option naming it, its path and its kind (:data:`KINDS`)."""

    option: str
    path: str | Path | None
    kind: str
    folder: bool = False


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


def _head(p: Path, n: int = 128) -> bytes | None:
    try:
        with p.open("rb") as f:
            return f.read(n)
    except OSError:
        return None


def check_outputs(outputs: Sequence[Output], inputs: Sequence[tuple[str, str | Path | None]] = (),
                  force: bool = False) -> None:
    """Refuse (:class:`OutputError`, one line) outputs that would fail or destroy something.

    :param inputs: (what, path) of every file the run reads, e.g.
        ``("configuration", args.config)``; None paths are skipped.
    :param force: overwrite existing files of another kind.
    """
    ins = [(what, Path(p)) for what, p in inputs if p]
    seen: list[Output] = []
    for out in outputs:
        if out.path is None or out.path == "":
            continue
        p = Path(out.path)
        opt = out.option
        for what, q in ins:
            if _same(p, q):
                raise OutputError(f"{opt}: {p} is the {what} of this run; choose another path")
        for other in seen:
            if _same(p, Path(str(other.path))):
                raise OutputError(f"{other.option} and {opt} both name {p}; give each its own path")
        seen.append(out)
        if out.folder:
            _check_folder(out, p, force)
        else:
            check_file(out, p, force)


def check_file(out: Output, p: Path, force: bool) -> None:
    """The file rules of :func:`check_outputs` for one file (a rotated part, a named child)."""
    opt = out.option
    if p.is_dir():
        raise OutputError(f"{opt}: {p} is a folder; give a file name")
    parent = p.parent if str(p.parent) else Path(".")
    if not parent.exists():
        raise OutputError(f"{opt}: folder {parent} does not exist")
    if not parent.is_dir():
        raise OutputError(f"{opt}: {parent} is not a folder")
    if p.exists() and not p.is_file():
        raise OutputError(f"{opt}: {p} is not a regular file")
    if not _writable_folder(parent):
        raise OutputError(f"{opt}: cannot write in {parent}")
    if p.exists():
        head = _head(p)
        if head is None:
            raise OutputError(f"{opt}: {p} cannot be read")
        if head and not force and not KINDS[out.kind](p, head):
            raise OutputError(f"{opt}: {p} exists and is not {NAMES[out.kind]}; "
                              "use --force to overwrite it")


def _check_folder(out: Output, p: Path, force: bool) -> None:
    opt = out.option
    if p.exists() and not p.is_dir():
        raise OutputError(f"{opt}: {p} is a file, not a folder")
    if p.is_dir():
        if not _writable_folder(p):
            raise OutputError(f"{opt}: cannot write in {p}")
        if not force and any(p.iterdir()) and not FOLDER_KINDS[out.kind](p):
            raise OutputError(f"{opt}: {p} holds other files and is not {NAMES[out.kind]}; "
                              "use --force to write into it")
        return
    anc = p.parent if str(p.parent) else Path(".")
    while not anc.exists():
        anc = anc.parent
    if not anc.is_dir():
        raise OutputError(f"{opt}: {anc} is not a folder")
    if not _writable_folder(anc):
        raise OutputError(f"{opt}: cannot create {p} (cannot write in {anc})")


def child(folder: str | Path, name: str, what: str = "a file name") -> Path:
    """``folder / name`` for a ``name`` made from input text, refused if it leaves ``folder``.

    A name is one path component: no ``/`` or NUL, not ``.`` or ``..``, not
    hidden (a leading ``.``), at most 200 bytes.
    """
    bad = (not name or "/" in name or "\\" in name or "\0" in name or name.startswith(".")
           or len(name.encode("utf-8", "surrogateescape")) > 200)
    if bad:
        raise OutputError(f"{what} {name!r} cannot be a file name (one path component, no "
                          "'/', not starting with '.')")
    return Path(folder) / name


def lock(path: str | Path, what: str = "") -> int:
    """An exclusive lock on ``path`` (a file, created if missing and never truncated, or a
    folder): the open descriptor holding it; close it to let go.

    A second writer, in this process or another, is refused at once
    (:class:`OutputError`: "another run is writing ..."); the lock goes with
    the process, so a killed writer never leaves it held.
    """
    p = Path(path)
    flags = os.O_RDONLY if p.is_dir() else os.O_RDWR | os.O_CREAT
    fd = os.open(p, flags | os.O_CLOEXEC, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        os.close(fd)
        raise OutputError(f"{what + ': ' if what else ''}another run is writing {p}; "
                          "wait for it or choose another path") from None
    return fd


@contextmanager
def exclusive(path: str | Path, what: str = "") -> Iterator[int]:
    """:func:`lock` for the ``with`` block."""
    fd = lock(path, what)
    try:
        yield fd
    finally:
        os.close(fd)


def write_whole(fd: int, data: bytes, whole: int) -> int:
    """Append ``data`` (whole records) at offset ``whole`` of ``fd``; the new whole size.

    A write that stops short (a full disk) is cut back to ``whole`` and
    raised as :class:`WriteError`, so the file never ends in part of a record.
    """
    view = memoryview(data)
    done = 0
    try:
        while done < len(view):
            n = os.pwrite(fd, view[done:], whole + done)
            if n <= 0:
                raise OSError(28, os.strerror(28))
            done += n
    except OSError as exc:
        try:
            os.ftruncate(fd, whole)
        except OSError:
            pass
        raise WriteError(exc.errno, exc.strerror or str(exc)) from exc
    return whole + done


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
    with _whole():
        try:
            yield tmp
            with tmp.open("rb") as f:
                os.fsync(f.fileno())
            os.replace(tmp, final)
        finally:
            if tmp.exists():
                tmp.unlink()


def write_atomic(path: str | Path, data: bytes) -> None:
    """``data`` as the whole of ``path``, or ``path`` as it was (a full disk leaves no scrap)."""
    with atomic_path(path) as tmp:
        with open(tmp, "xb") as f:
            f.write(data)


@contextmanager
def atomic_folder(folder: str | Path) -> Iterator[Path]:
    """A temporary folder whose files are renamed into ``folder`` (created) on success.

    Each file lands whole (one rename each); a file not written this time is
    left as it was. ``folder`` is locked (:func:`lock`) meanwhile: a second
    writer of it is refused at once.
    """
    final = Path(folder)
    final.mkdir(parents=True, exist_ok=True)
    held = lock(final)  # a second run writing the same folder is refused, not mixed in
    try:
        tmp = Path(tempfile.mkdtemp(prefix=".tmp-", dir=final))
        with _whole():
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
    finally:
        os.close(held)


__all__ = ["FOLDER_KINDS", "INPUT_LIMIT", "KINDS", "NAMES", "InputError", "Output", "OutputError", "WriteError", "atomic_folder",
           "atomic_path", "check_file", "check_outputs", "child", "exclusive", "lock",
           "register", "read_input", "write_atomic", "write_whole"]
