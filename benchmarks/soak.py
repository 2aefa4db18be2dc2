"""Soak: hours of simulated bench time in lockstep with random faults and a frame log.

The run is cut into segments (10 s of bench time by default). Each segment
builds a fresh in-process bench with a random mode, operator and fault
(set-point blackout, lost or frozen feedback, bit flips, duplicates,
masquerade, delays, delays of whole 256 ms counter periods, reordering, a
babbling node), records every frame to a
BLF log, runs, and then checks:

* no crash, no traceback out of the loop;
* every frame put on the bus is in the log (read back with python-can);
* a set-point blackout put the node in its safe state <= 10 ms after the last
  valid set point, and it stayed there;
* lost feedback halted the loop <= 3 cycles after the first missing frame;
* frames delayed by whole counter periods (every 1st to 3rd frame) halted the
  run within three of them (the anomaly window) and a cycle;
* not one frame a fault produced (corrupted, duplicated, frozen, masqueraded)
  was applied by its receiver.

Run: ``python benchmarks/soak.py [--hours 1] [--segment 10] [--seed 1]``. It prints
one line per failed check (none expected) and a summary of its figures.
"""

from __future__ import annotations

import argparse
import random
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path


import can

from dyrac.dbc import E2EStatus, NodeState
from dyrac.dbc.e2e import APPLICABLE
from dyrac.harness.rig import SimRig
from dyrac.harness.config import load_config
from dyrac.harness.progress import ProgressLine
from dyrac.hal import endpoint as endpoint_mod
from dyrac.hal.faults import FaultyBus

import results_page  # benchmarks/results_page.py: --record
from results_page import add_record_option

SETPOINTS = ("JOINT_CMD", "STIFF_CMD", "HANDLE_CMD")
STATES = ("JOINT_STATE", "STIFF_STATE", "HANDLE_STATE")
ALL = SETPOINTS + STATES


def random_fault(rng: random.Random, seg: float) -> tuple[str, str]:
    t0 = round(rng.uniform(1.0, seg - 2.0), 3)
    kind = rng.choice(["blackout", "stale", "flip", "dup", "freeze", "masquerade", "delay",
                       "delay256", "reorder", "babble", "none"])
    if kind == "blackout":
        return kind, f"drop:{rng.choice(SETPOINTS)}@{t0}-{t0 + rng.uniform(0.02, 0.5):.3f}"
    if kind == "stale":
        return kind, f"drop:{rng.choice(STATES)}@{t0}-{t0 + rng.uniform(0.005, 0.3):.3f}"
    if kind == "flip":
        return kind, f"flip:{rng.choice(ALL)}@{t0}-{t0 + 1.0:.3f},every={rng.randint(3, 20)}"
    if kind == "dup":
        return kind, f"dup:{rng.choice(ALL)}@{t0}-{t0 + 1.0:.3f}"
    if kind == "freeze":
        return kind, f"freeze:{rng.choice(ALL)}@{t0}-{t0 + 0.002:.3f}"
    if kind == "masquerade":
        a, b = rng.sample(ALL, 2)
        return kind, f"masquerade:{a}@{t0}-{t0 + 0.002:.3f},as={b}"
    if kind == "delay":
        return kind, f"delay:{rng.choice(ALL)}@{t0}-{t0 + 0.001:.3f},ms=2"
    if kind == "delay256":  # whole counter periods late: the counter a fresh frame would carry
        return kind, (f"delay:{rng.choice(ALL)}@{t0}-{t0 + 0.5:.3f},ms={256 * rng.randint(1, 3)},"
                      f"every={rng.randint(1, 4)}")
    if kind == "reorder":
        return kind, f"reorder:{rng.choice(ALL)}@{t0}-{t0 + 1.0:.3f},every={rng.randint(5, 30)}"
    if kind == "babble":
        return kind, f"babble:0x{rng.randint(1, 0x7FF):03X}@{t0}-{t0 + 0.2:.3f},rate={rng.randint(1, 20)}"
    return kind, ""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_record_option(ap)
    ap.add_argument("--hours", type=float, default=1.0)
    ap.add_argument("--segment", type=float, default=10.0, help="bench seconds per segment")
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    segments = max(1, round(args.hours * 3600 / args.segment))

    seen: dict[int, tuple[E2EStatus, object]] = {}
    real_accept = endpoint_mod.RxFrame.accept

    def accept(self, msg):  # records what every receiver did with every frame
        status = real_accept(self, msg)
        seen[id(msg)] = (status, msg)
        return status

    endpoint_mod.RxFrame.accept = accept
    failures: list[str] = []
    kinds: Counter[str] = Counter()
    figures: dict[str, list[float]] = {"blackout_to_safe_ms": [], "stale_detect_cycles": [],
                                       "late_frame_to_halt_ms": []}
    frames_logged = produced_total = applied_bad = 0
    wall0 = time.perf_counter()
    bar = ProgressLine("soak", segments * args.segment)
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(segments):
            kind, spec = random_fault(rng, args.segment)
            kinds[kind] += 1
            mode = rng.choice("HLA")
            op = rng.choice(["step", "reach", "strike", "chirp", "hold"])
            cfg = load_config(overrides={"operator.profile": op})
            log = Path(tmp) / f"seg{i}.blf"
            seen.clear()
            try:
                with SimRig(cfg, log=str(log), faults=[spec] if spec else [],
                              track_faults=True) as rig:
                    result = rig.run(cfg, args.segment, mode=mode)
                    sent = sum(b.inner.sent if isinstance(b, FaultyBus) else b.sent
                               for b in rig.buses)
                    produced = [m for b in rig.buses if isinstance(b, FaultyBus) and b.produced
                                for m in b.produced]
                    act, hdl = rig.actuator, rig.handle
                    bad = [m for m in produced if id(m) in seen and seen[id(m)][1] is m
                           and seen[id(m)][0] in APPLICABLE]
            except Exception as exc:  # a crash is a failed soak
                failures.append(f"segment {i} {spec}: crashed: {type(exc).__name__}: {exc}")
                continue
            logged = sum(1 for _ in can.LogReader(str(log)))
            log.unlink()
            frames_logged += logged
            produced_total += len(produced)
            applied_bad += len(bad)
            where = f"segment {i} ({mode}, {op}, {spec or 'no fault'})"
            if logged != sent:
                failures.append(f"{where}: {sent} frames sent, {logged} in the log")
            if bad:
                failures.append(f"{where}: {len(bad)} injected frames applied")
            if kind == "blackout":
                t0 = float(spec.split("@")[1].split("-")[0])
                node = hdl if "HANDLE" in spec else act
                faults = [t for t, s, f in node.transitions if s == NodeState.FAULT]
                if not faults:
                    failures.append(f"{where}: no safe state")
                else:
                    dt = faults[0] - (t0 - 0.001)
                    figures["blackout_to_safe_ms"].append(dt * 1e3)
                    if dt > 0.010 + 1e-9 or node.state != NodeState.FAULT:
                        failures.append(f"{where}: safe state after {dt * 1e3:.1f} ms, "
                                        f"ended {node.state.name}")
            if kind == "stale":
                t0 = float(spec.split("@")[1].split("-")[0])
                halts = [e for e in result.safety_events if e["kind"] == "safe_state"
                         and e["node"] == "loop"]
                dur = float(spec.split("-")[1].split(",")[0]) - t0
                if dur >= 0.003:
                    if not halts:
                        failures.append(f"{where}: stale feedback not detected")
                    else:
                        cyc = round((halts[0]["t"] - t0) / 0.001) + 1
                        figures["stale_detect_cycles"].append(cyc)
                        if cyc > 3:
                            failures.append(f"{where}: stale feedback detected after {cyc} cycles")
            if kind == "delay256":
                t0 = float(spec.split("@")[1].split("-")[0])
                first_late = t0 + int(spec.split("ms=")[1].split(",")[0]) / 1000
                every = int(spec.split("every=")[1])
                halts = [e for e in result.safety_events if e["kind"] == "safe_state"
                         and e["node"] == "loop"]
                # three anomalies of one message within eight frames trip its receiver's window
                if every <= 3 and first_late < args.segment - 0.1:
                    if not halts:
                        failures.append(f"{where}: frames of whole counter periods late, no halt")
                    else:  # (every frame late: the blackout it makes halted the run before)
                        dt = halts[0]["t"] - first_late
                        if dt >= 0:
                            figures["late_frame_to_halt_ms"].append(dt * 1e3)
                        if dt > (3 * every + 2) * 0.001 + 1e-9:
                            failures.append(f"{where}: halted {dt * 1e3:.1f} ms after the first late frame")
            bar.update((i + 1) * args.segment, f"segment {i + 1}/{segments}, {len(failures)} failed checks")
    bar.finish(f"{segments} segments, {len(failures)} failed checks")
    endpoint_mod.RxFrame.accept = real_accept
    wall = time.perf_counter() - wall0
    print(f"soak: {segments * args.segment / 3600:.2f} h of bench time in {wall:.0f} s wall "
          f"({segments * args.segment / wall:.1f}x real time), {segments} segments")
    print(f"  faults: {dict(kinds)}")
    print(f"  frames logged and checked: {frames_logged}; frames made by faults: {produced_total}, "
          f"applied: {applied_bad}")
    for name, vals in figures.items():
        if vals:
            print(f"  {name}: n={len(vals)}, max {max(vals):.2f}, min {min(vals):.2f}")
    print(f"  failed checks: {len(failures)}")
    for f in failures[:50]:
        print("   ", f)
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(results_page.main(main, "soak"))
