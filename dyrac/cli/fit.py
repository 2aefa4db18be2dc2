"""``dyrac fit``: fit the synthetic participants' free parameters to the paper's H and L results.

The procedure is :mod:`dyrac.experiment.runs.fit`'s; this module is its command
line. It writes ``experiment/participants/participant_fit.toml`` (or ``--out``) after every
improvement, atomically, so a fit stopped by a signal leaves the best
evaluation so far in a whole file and ends with 130 (SIGINT) or 143
(SIGTERM, SIGHUP: 129) like every other command.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

from .common import Range, UsageError, seed_arg
from dyrac.hal.interrupts import stop_on_signals


def seeds_arg(text: str) -> tuple[int, ...]:
    """``101,102`` or ``101-104`` (or a mix): at least two distinct seeds (argparse type)."""
    out: list[int] = []
    try:
        for part in text.split(","):
            if "-" in part.strip()[1:]:
                a, b = part.split("-", 1)
                lo, hi = seed_arg(a.strip()), seed_arg(b.strip())
                if hi < lo:
                    raise ValueError
                out += range(lo, hi + 1)
            else:
                out.append(seed_arg(part.strip()))
    except (ValueError, argparse.ArgumentTypeError):
        raise argparse.ArgumentTypeError(f"{text!r}: seeds as a list (101,102) or a range (101-104)") from None
    if len(set(out)) < 2:
        raise argparse.ArgumentTypeError(
            f"{text!r}: at least two samples (one sample of 24 scatters too much to fit on)")
    return tuple(dict.fromkeys(out))


def add_subparser(sub: argparse._SubParsersAction) -> None:
    from dyrac.experiment.runs.fit import DEFAULT_SEEDS
    from dyrac.experiment.participants.synthetic import FIT_PATH

    p = sub.add_parser(
        "fit", help="fit the synthetic participants' free parameters to the paper's H and L results",
        description="Fit the synthetic participants' twelve free parameters and their spread to the "
                    "paper's H and L results only (the adaptive conditions are predictions): "
                    "Levenberg-Marquardt over several pooled samples of participants, each "
                    "evaluation a batch simulation of the training and reference phases. Writes "
                    "--out after every improvement (a stopped fit keeps the best so far).")
    p.add_argument("--participants", type=Range("--participants", int, 2, 10_000, "a number of participants"),
                   default=None, metavar="N",
                   help="synthetic participants per sample, numbered from 1 (default: the study "
                        "protocol's, 24)")
    p.add_argument("--trials", type=Range("--trials", int, 2, 1000, "trials per block"), default=None,
                   metavar="N",
                   help="trials per block (default: the protocol's; an even number)")
    p.add_argument("--iterations", type=Range("--iterations", int, 0, 1000, "a number of Jacobians"),
                   default=10, metavar="N", help="Jacobians (default 10)")
    p.add_argument("--jobs", type=Range("--jobs", int, 1, 256, "worker processes"), default=2, metavar="N",
                   help="worker processes (default 2)")
    p.add_argument("--seeds", type=seeds_arg, default=DEFAULT_SEEDS, metavar="LIST",
                   help=f"the samples the fit sees, pooled into one population: a list (101,102) or "
                        f"a range (101-104) of seeds, at least two (default {DEFAULT_SEEDS[0]}-"
                        f"{DEFAULT_SEEDS[-1]}; the study's own sample, seed 1, is not among them: "
                        "it is judged as held out)")
    p.add_argument("--out", metavar="FILE", default=str(FIT_PATH), help=f"output file (default {FIT_PATH})")
    p.add_argument("--force", action="store_true",
                   help="overwrite an existing --out file that is not a fit's file")
    p.add_argument("--start", metavar="FILE", default=None,
                   help="start from the [fitted] values of an earlier fit's file (default: the "
                        "literature values)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from dyrac.experiment.runs import fit
    from dyrac.experiment.domain.study_protocol import load_study_protocol
    from dyrac.harness.config import load_config

    if args.trials is not None and args.trials % 2:
        raise UsageError(f"--trials must be even (the counted precision trials come in pairs), got {args.trials}")
    protocol = load_study_protocol(None)
    participants = args.participants or int(protocol.table("study")["participants"])
    out = Path(args.out)
    fit.check_fit_out(out, args.start, args.force)
    start: dict[str, float] | None = None
    earlier: tuple[int, ...] = ()
    # the fit starts from the literature values, not from an earlier fit
    setup = fit.Setup(load_config(None, None), protocol.raw, tuple(range(1, participants + 1)),
                      args.trials, args.seeds)
    if args.start is not None:
        try:
            start = fit.read_fit(Path(args.start), strict=True)
            warning = fit.check_start(Path(args.start), setup)
            earlier = tuple(s for s in fit.seen_seeds(Path(args.start)) if s not in args.seeds)
        except FileNotFoundError:
            raise UsageError(f"--start {args.start}: no such file") from None
        except (OSError, ValueError, tomllib.TOMLDecodeError) as exc:
            raise UsageError(f"--start {args.start}: {getattr(exc, 'strerror', None) or exc}") from None
        if warning:
            print(f"dyrac fit: warning: --start {args.start}: {warning}", file=sys.stderr)
    with stop_on_signals(raise_=True) as stop:
        try:
            x, sim, cost = fit.fit(setup, args.iterations, args.jobs, out=out, start=start,
                                   started_from=Path(args.start).name if args.start else None,
                                   earlier=earlier)
        except KeyboardInterrupt:
            print(f"dyrac fit: {stop.reason or 'interrupted'}: {args.out} holds the best evaluation "
                  "so far (if any)", file=sys.stderr)
            return stop.status or 130
    print(f"wrote {args.out} (cost {cost:.4f})")
    return 0
