"""The run summary (``--json``) and its one-paragraph text form."""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

from dyrac.loop.runner import RunResult
from dyrac.loop.trace import TraceSummary, TraceWriter

from .common import UsageError


def open_trace(path: str | None, background: bool = False) -> TraceWriter | None:
    """The ``--trace`` file, opened before the run so that a bad path costs no run (exit 2)."""
    if not path:
        return None
    try:
        return TraceWriter(path, background=background)
    except OSError as exc:
        raise UsageError(f"--trace {path}: {exc.strerror or exc}") from None


#: the exit status of a run stopped because a file could not be written (a full disk, an I/O
#: error): not bad input (2) and not a halt of the bench's own (1)
from .main import EXIT_WRITE_FAILED  # noqa: E402 (one figure for every command)


def stop_check(stop: Any, trace: TraceWriter | None) -> Any:
    """The loop's per-cycle stop check: a signal, or a trace that could not be written
    (the run halts through its halt path at once, with the reason)."""
    if trace is None:
        return lambda: stop.reason or stop.is_set()
    return lambda: stop.reason or trace.failed() or stop.is_set()


def close_trace(trace: TraceWriter | None) -> OSError | None:
    """Close the trace; the write error that stopped it, if any (reported after the summary)."""
    if trace is None:
        return None
    try:
        trace.close()
    except OSError as exc:
        return exc
    return None


def run_summary(result: RunResult, rows: TraceSummary | None, cfg: dict[str, Any]) -> dict[str, Any]:
    s = result.summary()
    s["operator"] = cfg["operator"]["profile"]
    s["interface"] = cfg["bus"]["interface"]
    s["channel"] = cfg["bus"]["channel"]
    if rows is not None:
        s.update(rows.summary())
    return s


def describe(s: dict[str, Any]) -> str:
    lines = [f"mode {s['mode']}, operator {s['operator']}, {s['clock']} on {s['interface']}: "
             f"{s['cycles']} cycles, {s['sim_time_s']:.3f} s bench time in {s['wall_time_s']:.3f} s "
             f"({s['realtime_factor']:.1f}x real time), {s['overruns']} overruns, "
             f"{s['missing_inputs']} missing inputs"]
    if "final" in s:
        f, p = s["final"], s["peaks"]
        lines.append(f"end: handle {f['handle_pos']:+.4f} rad, tool {f['tool_pos']:+.4f} rad, "
                     f"k {f['k']:.2f} N m/rad, b {f['b']:.4f} N m s/rad")
        lines.append(f"peaks: tracking error {p['tracking_error_rad']:.4f} rad, handle torque "
                     f"{p['handle_torque_cmd_nm']:.3f} N m, tool velocity {p['tool_vel_rad_s']:.3f} rad/s")
    if s.get("clock") == "realtime":
        t = s["timing"]
        lines.append(f"timing: period p50 {t['period_p50'] * 1e6:.0f} us, p99 {t['period_p99'] * 1e6:.0f} us, "
                     f"lateness p99 {t['lateness_p99'] * 1e6:.0f} us, max {t['lateness_max'] * 1e6:.0f} us")
    if "realtime" in s:
        r = s["realtime"]
        lines.append(f"real time: {r.get('scheduler')}, cpus {','.join(map(str, r.get('cpus', []))) or '-'}, "
                     f"memory {'locked' if r.get('memory_locked') else 'not locked'}, gc {r.get('gc')}")
    if "telemetry_process" in s:
        t = s["telemetry_process"]
        lines.append(f"telemetry process: {t['consumed_rows']} rows, {t['logged_frames']} frames logged, "
                     f"{t['dropped_rows']} rows and {t['dropped_frames']} frames dropped")
    lines.append("nodes: " + "; ".join(s["node_states"].values()))
    for e in s.get("safety_events", ()):
        if e.get("kind") == "override":
            lines.append(f"override: {e['detail']}")
    if s.get("stop_reason"):
        lines.append(f"stopped: {s['stop_reason']}")
    return "\n".join(lines)


def report_run(args: argparse.Namespace, result: RunResult, rows: TraceSummary,
               cfg: dict[str, Any], interrupts: Any = None, extra: dict[str, Any] | None = None,
               write_error: OSError | None = None) -> int:
    """Print the summary (text or ``--json``); exit status 1 if halted, 130/143/129 if
    interrupted, :data:`EXIT_WRITE_FAILED` if a file could not be written.

    ``extra``: more keys of the summary (``realtime``: the settings in effect,
    ``telemetry_process``: the hand-off's counts).
    """
    summary = run_summary(result, rows, cfg)
    summary.update(extra or {})
    if write_error is not None:
        summary["write_error"] = write_error.strerror or str(write_error)
    if args.json:
        json.dump(summary, sys.stdout, indent=2)
        sys.stdout.write("\n")
    else:
        print(describe(summary))
    if write_error is not None:
        print(f"dyrac {args.command}: error: {write_error.strerror or write_error}", file=sys.stderr)
        return EXIT_WRITE_FAILED
    if interrupts is not None and interrupts.signum is not None:
        print(f"dyrac {args.command}: {result.stop_reason or 'interrupted'}", file=sys.stderr)
        return interrupts.status
    if result.stop_reason:
        print(f"dyrac {args.command}: stopped: {result.stop_reason}", file=sys.stderr)
        return 1
    return 0
