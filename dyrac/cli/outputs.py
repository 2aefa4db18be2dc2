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
import re
from pathlib import Path
from typing import Sequence

from dyrac.hal import files
from dyrac.hal.files import (FOLDER_KINDS, KINDS, Output, OutputError, atomic_folder, atomic_path,
                             child, exclusive)

from .common import UsageError


def _trace_header(p: Path, b: bytes) -> bool:
    from dyrac.loop.trace import COLUMNS

    return b.startswith(",".join(COLUMNS[:3]).encode())


files.register("trace", "a trace (a CSV starting with the trace header)", _trace_header)
files.register("schema", "a trace's schema (a Frictionless Table Schema)",
               lambda p, b: b.startswith(b'{\n  "$schema": "https://specs.frictionlessdata.io/'))


_SHIPPED = {"defaults.toml": "shipped configuration", "dyrac.dbc": "shipped DBC",
            "study_protocol.toml": "shipped protocol", "participant_fit.toml": "shipped participant fit"}


def shipped_inputs() -> list[tuple[str, Path]]:
    """The data files the package ships (its DBC, defaults, protocol, fit, the paper's results):
    never an output, whatever the run reads (``--force`` does not change that)."""
    import dyrac.dbc
    import dyrac.experiment
    import dyrac.harness

    out = []
    for pkg in (dyrac.dbc, dyrac.harness, dyrac.experiment):
        folder = Path(str(pkg.__file__)).parent
        out += [(_SHIPPED.get(p.name, f"shipped file {p.name}"), p) for p in sorted(folder.rglob("*"))
                if p.suffix in (".dbc", ".toml", ".identity") and p.is_file()]
    return out


def check_outputs(outputs: Sequence[Output], inputs: Sequence[tuple[str, str | Path | None]] = (),
                  force: bool = False) -> None:
    """Refuse (:class:`UsageError`, one line) outputs that would fail or destroy something.

    :func:`dyrac.hal.files.check_outputs` with the shipped files as inputs of every run.
    """
    try:
        files.check_outputs(outputs, [*inputs, *shipped_inputs()], force)
    except OutputError as exc:
        raise UsageError(str(exc)) from None


def check_run_outputs(args: argparse.Namespace, cfg: dict) -> None:
    """``dyrac sim``/``dyrac run``: --trace, --log (its rotated parts too) and --rrd against
    the run's inputs."""
    from dyrac.dbc.protocol import DEFAULT_DBC

    from dyrac.loop.trace import schema_path

    trace = getattr(args, "trace", None)
    force = bool(getattr(args, "force", False))
    outputs = [Output("--trace", trace, "trace"),
               Output("--trace (its schema)", schema_path(trace) if trace and Path(trace).name else None,
                      "schema"),
               Output("--log", getattr(args, "log", None), "log"),
               Output("--rrd", getattr(args, "rrd", None), "rrd")]
    inputs = [("configuration", getattr(args, "config", None)),
              ("DBC", cfg["bus"]["dbc"] or DEFAULT_DBC)]
    check_outputs(outputs, inputs, force)
    log = getattr(args, "log", None)
    if log and (getattr(args, "log_max_size", 0) or getattr(args, "log_max_duration", 0)):
        check_rotated_parts(log, [*inputs, *shipped_inputs(),
                                  *((o.option, o.path) for o in outputs if o.kind != "log")], force)


def rotated_parts(log: str | Path) -> tuple[Path, re.Pattern[str]]:
    """The folder of a rotated log's parts and the pattern of their names (NAME_000.EXT, ...)."""
    from dyrac.hal.log import log_suffix

    p = Path(log)
    suffix = log_suffix(p)
    stem = p.name[: len(p.name) - len(suffix)]
    return (p.parent if str(p.parent) else Path(".")), \
        re.compile(re.escape(stem) + r"_[0-9]{3,}" + re.escape(suffix), re.IGNORECASE)


def check_rotated_parts(log: str | Path, others: Sequence[tuple[str, str | Path | None]],
                        force: bool) -> None:
    """Every name the rotation may write: no input or other output among them, and each
    existing one a frame log (or ``force``)."""
    folder, pattern = rotated_parts(log)
    for what, q in others:
        if not q:
            continue
        q = Path(q)
        if pattern.fullmatch(q.name) and files._same(q.parent if str(q.parent) else Path("."), folder):
            raise UsageError(f"--log: the rotated parts of {log} would include {q}, the {what} "
                             "of this run; choose another name")
    if not folder.is_dir():
        return
    for q in sorted(folder.iterdir()):
        if pattern.fullmatch(q.name):
            try:
                files.check_file(Output("--log (a rotated part)", q, "log"), q, force)
            except OutputError as exc:
                raise UsageError(str(exc)) from None


def add_force(p: argparse.ArgumentParser) -> None:
    """The ``--force`` option: overwrite existing files that are not outputs of this kind."""
    p.add_argument("--force", action="store_true",
                   help="overwrite existing files that are not previous outputs of the same kind")


__all__ = ["FOLDER_KINDS", "KINDS", "Output", "add_force", "check_run_outputs", "atomic_folder", "atomic_path",
           "check_outputs", "child", "exclusive", "shipped_inputs"]
