"""``dyrac sysid``: identify the perceived impedance per mode and draw the paper's Bode figure."""

from __future__ import annotations

import argparse
import sys
from dataclasses import replace
from pathlib import Path

from dyrac.loop.impedance import MODES

from ..harness.config import load_config
from ..harness.parts import protocol_from
from ..harness.progress import ProgressLine
from .common import Range, UsageError, add_config, need, print_json
from dyrac.hal.files import OutputError
from dyrac.hal.interrupts import stop_on_signals

from .outputs import Output, add_force, atomic_path, check_outputs, exclusive

DEFAULT_OUT = "out/sysid"
PAPER_A_RESONANCE_HZ = 6.5


def add_subparser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sysid", help="identify the perceived impedance per mode (Bode plot)",
                       description="Excite the closed loop through the bus with a handle chirp "
                                   "(simulated bench, lockstep), estimate the perceived impedance "
                                   "-handle torque/handle position and the tool/handle motion "
                                   "per mode, overlay the analytic curves for H and L, and write "
                                   "OUT/bode.png and OUT/bode.csv.")
    add_config(p)
    p.add_argument("--mode", nargs="+", choices=MODES, default=list(MODES), metavar="MODE",
                   help="modes to identify: H, L and/or A (default: all three)")
    p.add_argument("--out", metavar="DIR", default=DEFAULT_OUT,
                   help=f"folder for bode.png and bode.csv (default {DEFAULT_OUT}, created)")
    p.add_argument("--amplitude", type=Range("--amplitude", float, 0, 1, "a chirp amplitude in rad", lo_open=True),
                   metavar="RAD",
                   help="chirp amplitude for every mode (default per mode: H 0.02, L 0.005, A 0.05)")
    p.add_argument("--f0", type=Range("--f0", float, 0, 500, "a frequency in Hz", lo_open=True), default=1.0, metavar="HZ", help="sweep start (default 1)")
    p.add_argument("--f1", type=Range("--f1", float, 0, 500, "a frequency in Hz", lo_open=True), default=30.0, metavar="HZ", help="sweep end (default 30)")
    p.add_argument("--sweep-time", type=Range("--sweep-time", float, 0, 3600, "seconds of chirp", lo_open=True),
                   default=30.0, metavar="SECONDS",
                   help="sweep duration in bench time (default 30)")
    p.add_argument("--tail", type=Range("--tail", float, 0, 600, "seconds of ring-down"), default=10.0, metavar="SECONDS",
                   help="ring-down recorded after the sweep (default 10)")
    p.add_argument("--resolution", type=Range("--resolution", float, 0.001, 10, "a frequency step in Hz"),
                   default=0.05, metavar="HZ",
                   help="frequency resolution of the estimate (default 0.05)")
    p.add_argument("--interface", choices=("inproc", "virtual"), default="inproc",
                   help="in-process bus carrying the frames (default inproc)")
    p.add_argument("--quiet", action="store_true", help="no progress line on stderr")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    add_force(p)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    need("matplotlib", "dyrac sysid (its Bode figure)")
    for name in ("f0", "f1", "sweep_time", "resolution"):
        v = getattr(args, name)
        if not (v > 0 and v < float("inf")):
            raise UsageError(f"--{name.replace('_', '-')} must be a positive number, got {v:g}")
    if not args.f0 < args.f1:
        raise UsageError(f"--f0 must be below --f1 ({args.f0:g} >= {args.f1:g})")
    if args.f1 >= 250.0:
        raise UsageError("--f1 must stay well below the loop's Nyquist frequency (500 Hz): < 250")
    if not args.tail >= 0:
        raise UsageError("--tail must be >= 0")
    if args.tail == float("inf"):
        raise UsageError("--tail must be finite")
    if args.amplitude is not None and not (0 < args.amplitude <= 1.0):
        raise UsageError("--amplitude must be in (0, 1] rad")
    modes = list(dict.fromkeys(args.mode))
    out = Path(args.out)
    png, csv = out / "bode.png", out / "bode.csv"
    inputs = [("configuration", args.config)]
    check_outputs([Output("--out", out, "sysid", folder=True)], inputs, args.force)
    if out.is_dir():  # the files in it
        check_outputs([Output("--out", png, "png"), Output("--out", csv, "bode")], inputs, args.force)
    created = not out.exists()
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UsageError(f"--out: cannot create {out}: {exc.strerror}") from None
    try:
        with exclusive(out, "--out"):  # a second sysid writing here is refused before it runs
            return _identify_into(args, out, modes)
    except OutputError as exc:
        raise UsageError(str(exc)) from None
    finally:
        if created and not any(out.iterdir()):  # refused, interrupted or failed: no empty folder
            out.rmdir()


def _identify_into(args: argparse.Namespace, out: Path, modes: list[str]) -> int:
    """Run the sweeps and write ``bode.png`` / ``bode.csv`` into ``out`` (locked by the caller)."""
    from dyrac.sysid.experiment import DEFAULT_AMPLITUDE, Excitation, SysidError, identify
    from dyrac.sysid.plot import write_csv, write_png

    png, csv = out / "bode.png", out / "bode.csv"
    cfg = load_config(args.config)
    protocol_from(cfg)  # the settings against the DBC
    base = Excitation(amplitude=1.0, f0=args.f0, f1=args.f1, sweep_time=args.sweep_time,
                      tail=args.tail, resolution=args.resolution)
    results = []
    bar = None if args.quiet else ProgressLine("dyrac sysid", base.duration * len(modes))
    with stop_on_signals(raise_=True) as stop:
        try:
            for i, mode in enumerate(modes):
                ex = replace(base, amplitude=args.amplitude or DEFAULT_AMPLITUDE[mode])
                print(f"dyrac sysid: mode {mode}: {ex.sweep_time + ex.tail:g} s of bench time",
                      file=sys.stderr, flush=True)
                before = i * base.duration

                def progress(t: float, mode: str = mode, before: float = before) -> None:
                    if bar is not None:
                        bar.update(before + t, f"mode {mode}")

                try:
                    results.append(identify(mode, ex, cfg=cfg, interface=args.interface,
                                            progress=progress))
                except SysidError as exc:
                    raise UsageError(str(exc)) from None
                if bar is not None:
                    bar.done = before + ex.duration
            if bar is not None:
                bar.finish(f"modes {' '.join(modes)}")
        except KeyboardInterrupt:
            pass  # nothing half-written: the files are written once every mode is in
    if stop.is_set():
        print(f"dyrac sysid: {stop.reason}: {len(results)} of {len(modes)} modes identified, "
              "nothing written", file=sys.stderr)
        if args.json:
            print_json({"modes": {}, "files": {}, "stop_reason": stop.reason, "interrupted": True})
        return stop.status
    with atomic_path(csv) as tmp:
        write_csv(results, tmp)
    with atomic_path(png) as tmp:
        write_png(results, tmp)
    by_mode = {r.mode: r.summary() for r in results}
    summary = {"modes": by_mode, "files": {"png": str(png), "csv": str(csv)}}
    if "A" in by_mode:
        by_mode["A"]["paper_resonance_hz"] = PAPER_A_RESONANCE_HZ
    if args.json:
        print_json(summary)
        return 0
    for r in results:
        s = by_mode[r.mode]
        line = f"mode {r.mode}: resonance {s['resonance_hz']:.3f} Hz (perceived impedance peak)"
        if r.model is not None:
            line += (f", analytic {s['analytic_resonance_hz']:.3f} Hz ({s['error_pct']:+.2f} %), "
                     f"sqrt(k/m)/2pi {s['natural_hz']:.3f} Hz")
        else:
            line += f", paper about {PAPER_A_RESONANCE_HZ:g} Hz (amplitude dependent)"
        line += f"; tool/handle peak {s['tool_resonance_hz']:.3f} Hz; chirp {s['amplitude_rad']:g} rad"
        if s["clipped"]:
            line += ", CLIPPED (torque or frame range saturated)"
        print(line)
    print(f"wrote {png} and {csv}")
    return 0
