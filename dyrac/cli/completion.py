"""``dyrac completion SHELL``: the shell completion script of the ``dyrac`` command (shtab)."""

from __future__ import annotations

import argparse

SHELLS = ("bash", "zsh", "tcsh")


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("completion", help="print the shell completion script of dyrac (bash, zsh, tcsh)",
                       description="Print a completion script for SHELL: every command, option and choice "
                                   "of dyrac, made from the command's own parser (shtab). Enable it with "
                                   "`eval \"$(dyrac completion bash)\"` in ~/.bashrc, or install it once: "
                                   "`dyrac completion bash > ~/.local/share/bash-completion/completions/dyrac` "
                                   "(zsh: `dyrac completion zsh > \"${fpath[1]}/_dyrac\"`).")
    p.add_argument("shell", choices=SHELLS, help="the shell to complete for")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from .common import need_module
    from .main import build_parser

    shtab = need_module("shtab", "dyrac completion")
    print(shtab.complete(build_parser(), shell=args.shell), end="")  # every command, options included
    return 0
