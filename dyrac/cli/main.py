"""The ``dyrac`` command. One module per subcommand, each with ``add_subparser``.

Whatever raises is one line: the user's errors exit 2, a file that cannot be
written 3, anything unforeseen 70 (``internal error: ...``; ``DYRAC_TRACEBACK=1``
prints where), a signal 128 + its number.

Start-up imports only what the command given needs: ``dyrac --help`` and
``dyrac --version`` load no subcommand, ``dyrac sim ...`` loads ``sim``'s module
alone (:data:`COMMANDS` holds the name, the module and the line ``--help``
shows). A SIGINT or SIGTERM from :func:`main`'s first line on ends the
command with 130 or 143 and one line, however far the start-up got.
"""

from __future__ import annotations

import importlib
import sys
from typing import TYPE_CHECKING, Sequence

from dyrac.hal.interrupts import clear as clear_interrupt, interrupted_status, stop_on_signals

if TYPE_CHECKING:
    import argparse
    from types import ModuleType

#: every subcommand: its name, its module in dyrac.cli, its line in ``dyrac --help``
#: (the same as the module's own ``help=``: tests/test_cli.py holds them together)
COMMANDS: tuple[tuple[str, str, str], ...] = (
    ("sim", "sim", "run the simulated bench (lockstep, in-process bus)"),
    ("run", "run", "run the loop against devices on a CAN bus"),
    ("sim-ecu", "sim_ecu", "serve simulated nodes on a CAN bus until stopped"),
    ("check", "check", "bring-up: is the bus sane and every node present and compatible?"),
    ("conformance", "conformance", "test one node (firmware or simulated) against the protocol"),
    ("busload", "busload", "worst-case bus load computed from the DBC"),
    ("replay", "replay", "replay a frame log onto a CAN bus"),
    ("monitor", "monitor", "decode every frame of a bus or a log into Rerun (passive)"),
    ("top", "top", "the bus decoded live in the terminal: rates, E2E, node states"),
    ("sysid", "sysid", "identify the perceived impedance per mode (Bode plot)"),
    ("experiment", "experiment", "run the paper's study (simulated participants, or --bench with a person)"),
    ("sweep", "sweep", "sweep impedance laws and the stiffness motor's bandwidth over the synthetic "
     "participants and both tasks"),
    ("analyze", "analyze", "the paper's analysis of a study (tables, hypotheses, plots)"),
    ("fit", "fit", "fit the synthetic participants' free parameters to the paper's H and L results"),
    ("completion", "completion", "print the shell completion script of dyrac (bash, zsh, tcsh)"),
)

#: errors that are the user's input or the bench's state: one line, exit 2 (module, class);
#: looked up only among the modules already imported (a class never loaded was never raised)
USER_ERRORS = (("dyrac.cli.common", "UsageError"), ("dyrac.harness.config", "ConfigError"),
               ("dyrac.dbc.codec", "DbcError"), ("dyrac.dbc.codec", "EncodeError"),
               ("dyrac.hal.bus", "BusError"), ("dyrac.telemetry", "TelemetryError"),
               ("dyrac.harness.rig", "IdentityError"), ("dyrac.hal.files", "OutputError"),
               ("dyrac.hal.files", "InputError"), ("dyrac.cli.common", "OptionRangeError"))


#: a file could not be written while the command ran (a full disk, a quota, an I/O error)
EXIT_WRITE_FAILED = 3
#: an error the tool did not foresee (sysexits' EX_SOFTWARE): one line, never a traceback
EXIT_INTERNAL = 70


def _write_failure(exc: OSError) -> bool:
    import errno

    files = sys.modules.get("dyrac.hal.files")
    if files is not None and isinstance(exc, files.WriteError):
        return True
    return exc.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG, errno.EIO)


def command_module(name: str) -> ModuleType:
    """The module of subcommand ``name`` (imported now)."""
    for command, module, _ in COMMANDS:
        if command == name:
            return importlib.import_module(f"dyrac.cli.{module}")
    raise KeyError(name)


def _user_errors() -> tuple[type[BaseException], ...]:
    found = []
    for module, name in USER_ERRORS:
        m = sys.modules.get(module)
        cls = getattr(m, name, None) if m is not None else None
        if isinstance(cls, type):
            found.append(cls)
    return tuple(found)


def version_text() -> str:
    from dyrac import __version__ as v
    from dyrac.dbc.identity import shipped_identity

    ident = shipped_identity()  # recorded beside the DBC: no parse (cantools) when the bytes match
    if ident is None:
        from dyrac.dbc import DbcError, load_protocol

        try:
            ident = load_protocol().identity
        except (DbcError, OSError) as exc:
            return f"dyrac-bench {v} (shipped DBC unreadable: {exc})"
    dbc = f"dyrac.dbc {ident.major}.{ident.minor}, protocol identity 0x{ident.dbc_hash:08x}"
    return f"dyrac-bench {v} ({dbc})"


def build_parser(only: str | None = None) -> argparse.ArgumentParser:
    """The command's parser: every subcommand's, or with ``only`` just that one's.

    With ``only`` the other subcommands are listed (``--help``, the choices of an
    error) without importing their modules; ``only=""`` imports none.
    """
    import argparse

    class Parser(argparse.ArgumentParser):
        """argparse with one-line errors (exit 2), as every other error of the tool."""

        def error(self, message: str) -> None:  # type: ignore[override]
            self.exit(2, f"{self.prog}: error: {message}\n")

    class Version(argparse.Action):
        """``--version``: the version, and the shipped DBC with its protocol identity."""

        def __init__(self, option_strings: Sequence[str], dest: str = argparse.SUPPRESS,
                     **kwargs: object) -> None:
            super().__init__(option_strings, dest=dest, nargs=0, default=argparse.SUPPRESS,
                             help="print the version, the shipped DBC and its protocol identity, and exit")

        def __call__(self, parser: argparse.ArgumentParser, *args: object) -> None:
            print(version_text())
            parser.exit(0)

    parser = Parser(prog="dyrac", description="Dyrac teleoperation bench: CAN-bus hardware "
                    "interface and firmware-in-the-loop harness.")
    parser.add_argument("-V", "--version", action=Version)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for name, _, line in COMMANDS:
        if only is None or name == only:
            command_module(name).add_subparser(sub)
        else:
            sub.add_parser(name, help=line)  # listed only: parsing never reaches it
    return parser


def _command_in(argv: Sequence[str]) -> str:
    """The subcommand named in ``argv`` ("" if none: the top level's options have no values)."""
    for arg in argv:
        if arg == "--":
            break
        if not arg.startswith("-"):
            return arg if any(arg == name for name, _, _ in COMMANDS) else ""
    return ""


_parsers: dict[str, argparse.ArgumentParser] = {}  # built once per command (in-process callers)


def main(argv: Sequence[str] | None = None) -> int:
    clear_interrupt()
    command = "dyrac"
    try:
        # SIGTERM as SIGINT from here on (status 143), start-up included; commands that stop
        # cleanly install their own inside
        with stop_on_signals(raise_=True) as stop:
            args_list = list(sys.argv[1:] if argv is None else argv)
            only = _command_in(args_list)
            command = f"dyrac {only}" if only else "dyrac"
            if only not in _parsers:
                _parsers[only] = build_parser(only)
            args, extra = _parsers[only].parse_known_args(args_list)
            command = f"dyrac {args.command}"
            if extra:  # argparse would name the top level ("dyrac: error"); the subcommand's they are
                print(f"{command}: error: unrecognized arguments: {' '.join(extra)} "
                      f"(see {command} --help)", file=sys.stderr)
                return 2
            status = int(args.run(args) or 0)
            if stop.is_set():
                # the signal's KeyboardInterrupt was swallowed on its way (C code that clears a
                # failed import's error, as xml.etree's accelerator does for pyexpat): the flag
                # stayed, and says how the command ends
                raise KeyboardInterrupt
            return status
    except KeyboardInterrupt:
        import signal

        status = interrupted_status()
        try:
            name = f" ({signal.Signals(status - 128).name})"
        except ValueError:
            name = ""
        print(f"{command}: interrupted{name}", file=sys.stderr)
        return status
    except BrokenPipeError:
        return 0
    except Exception as exc:
        if isinstance(exc, _user_errors()):
            print(f"{command}: error: {exc}", file=sys.stderr)
            return 2
        if isinstance(exc, OSError):  # a file or device the run needs: one line, not a traceback
            where = f"{exc.filename}: " if exc.filename else ""
            print(f"{command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
            return EXIT_WRITE_FAILED if _write_failure(exc) else 2
        if isinstance(exc, MemoryError):
            print(f"{command}: error: out of memory", file=sys.stderr)
            return EXIT_INTERNAL
        return _internal_error(command, exc)


def _internal_error(command: str, exc: BaseException) -> int:
    """Anything else (a defect of the tool, or a limit met deep in a library): one line naming
    it and status 70 (sysexits' EX_SOFTWARE); DYRAC_TRACEBACK=1 prints the traceback too."""
    import os

    if os.environ.get("DYRAC_TRACEBACK"):
        import traceback

        traceback.print_exception(exc)
    text = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
    print(f"{command}: internal error: {type(exc).__name__}{': ' + text[:300] if text else ''} "
          "(DYRAC_TRACEBACK=1 shows where)", file=sys.stderr)
    return EXIT_INTERNAL


if __name__ == "__main__":
    sys.exit(main())
