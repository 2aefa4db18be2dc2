"""The command-line reference, generated from the ``dyrac`` command's own argparse parsers.

When a build starts, ``cli/reference.md`` is written from ``dyrac.cli.main.build_parser()``:
one section per subcommand with its usage line, description and every option with its
choices, default and help. The file is generated, never edited (git ignores it): the
reference cannot drift from the parsers. ``render()`` is what the tests check.
"""

from __future__ import annotations

import argparse
from pathlib import Path

HEADER = """\
# Command reference

<!-- Generated from the argparse parsers by docs/_ext/cli_reference.py at every build: do not edit. -->

Generated from the parsers of the `dyrac` command at every build of these pages, so it says
exactly what `dyrac COMMAND --help` says. How the commands fit together, their exit statuses and
the bus options' precedence are in [Using the commands](index.md).
"""


def _cell(text: str) -> str:
    return " ".join(text.split()).replace("|", "\\|")


def _default(action: argparse.Action) -> str:
    d = action.default
    if d is None or d is argparse.SUPPRESS or d is False or action.nargs == 0:
        return ""
    if isinstance(d, (list, tuple)):
        if not d:
            return ""
        d = " ".join(str(x) for x in d)
    return f"`{d}`"


def _invocation(formatter: argparse.HelpFormatter, action: argparse.Action) -> str:
    return formatter._format_action_invocation(action)  # what --help prints in its left column


def _options(parser: argparse.ArgumentParser) -> list[str]:
    out: list[str] = []
    formatter = parser._get_formatter()
    for group in parser._action_groups:
        actions = [a for a in group._group_actions if a.help is not argparse.SUPPRESS
                   and not isinstance(a, (argparse._SubParsersAction, argparse._HelpAction))]
        if not actions:
            continue
        title = group.title or "options"
        out += ["", f"**{_cell(title)}**" + (f": {_cell(group.description)}" if group.description else ""), ""]
        out += ["| option | default | what |", "|---|---|---|"]
        for a in actions:
            inv = _invocation(formatter, a)
            help_text = a.help % {"default": a.default, "prog": parser.prog} if a.help and "%(" in a.help \
                else (a.help or "")
            out.append(f"| `{_cell(inv)}` | {_default(a)} | {_cell(help_text)} |")
    return out


def _usage(parser: argparse.ArgumentParser) -> list[str]:
    formatter = argparse.HelpFormatter(parser.prog, width=100)
    formatter.add_usage(parser.usage, parser._actions, parser._mutually_exclusive_groups)
    return ["```text", formatter.format_help().rstrip(), "```"]


def render() -> str:
    """The reference page as MyST markdown, from the parsers as they are now."""
    from dyrac.cli.main import build_parser

    top = build_parser()
    sub = next(a for a in top._actions if isinstance(a, argparse._SubParsersAction))
    helps = {c.dest: c.help for c in sub._choices_actions}
    lines = [HEADER, "## dyrac", "", _cell(top.description or "")]
    lines += [""] + _usage(top) + _options(top)
    lines += ["", "| command | what |", "|---|---|"]
    for name in sub.choices:
        lines.append(f"| [`dyrac {name}`](#dyrac-{name}) | {_cell(helps.get(name) or '')} |")
    for name, parser in sub.choices.items():
        lines += ["", f"## dyrac {name}", ""]
        if parser.description:
            lines += [_cell(parser.description), ""]
        lines += _usage(parser) + _options(parser)
        if parser.epilog:
            lines += ["", _cell(parser.epilog)]
    return "\n".join(lines).rstrip() + "\n"


def _write(app: object) -> None:
    path = Path(app.srcdir) / "cli" / "reference.md"  # type: ignore[attr-defined]
    text = render()
    if not path.exists() or path.read_text(encoding="utf-8") != text:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(text, encoding="utf-8")


def setup(app: object) -> dict[str, object]:
    app.connect("builder-inited", _write)  # type: ignore[attr-defined]
    return {"parallel_read_safe": True, "parallel_write_safe": True}
