"""Cost per cycle of the C reference actuator node beside the Python simulated actuator, one run.

Both nodes get the same frames a 1 kHz loop sends them (CONFIGURE, ENABLE,
then per cycle SYNC, JOINT_CMD, STIFF_CMD) and do all their work on them:
E2E checks, decoding, lifecycle and watchdog, the actuator model step,
encoding and E2E-protecting their state and status frames. Neither touches
a bus here (the C node's frames go to a callback that drops them, the
Python node's to a list), so the figures are the node's own cost per cycle,
not the kernel's. Two cases: free air (one model step per cycle) and in
contact with the wall (``contact_substeps`` sub-steps per cycle, the worst
case).

The C node is fed through one ctypes call per batch (firmware/ffi), so the
figure includes no per-frame Python.

Run: ``python benchmarks/bench_firmware.py [--cycles 20000] [--json]`` (it
builds the firmware first with ``make -C firmware``).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dyrac.dbc import NodeCommand, NodeTarget, load_protocol  # noqa: E402
from dyrac.hal.endpoint import Endpoint, Frame  # noqa: E402
from dyrac.sim_ecu.actuator import ActuatorNode  # noqa: E402
from tests import firmware as fw  # noqa: E402

import results_page  # benchmarks/results_page.py: --record
from results_page import add_record_option


def cycle_frames(protocol, cycles: int, wall: bool) -> list[tuple[int, bytes]]:
    p = protocol
    frames = [(p.NODE_CTRL.frame_id, p.NODE_CTRL.encode(0, NodeTarget.ALL, NodeCommand.CONFIGURE)),
              (p.NODE_CTRL.frame_id, p.NODE_CTRL.encode(1, NodeTarget.ALL, NodeCommand.ENABLE))]
    if wall:  # a wall just in front of the tool, a set point behind it: contact every cycle
        frames.append((p.ENV_CFG.frame_id, p.ENV_CFG.encode(0, 0.05, 1)))
    for k in range(cycles):
        c = k & 0xFF
        q = 0.3 if wall else 0.3 * math.sin(2 * math.pi * 0.5 * k * 1e-3)
        frames.append((p.SYNC.frame_id, p.SYNC.encode(c, k)))
        frames.append((p.JOINT_CMD.frame_id, p.JOINT_CMD.encode(c, q, cycle=k)))  # of SYNC(k)
        frames.append((p.STIFF_CMD.frame_id, p.STIFF_CMD.encode(c, 100.0, 0.8, cycle=k)))
    return frames


class _ListBus:
    """Hands the Python node its frames one by one, drops what it sends."""

    def __init__(self, msgs: list) -> None:
        self.msgs = msgs
        self.i = 0

    def recv(self, timeout=None):
        if self.i < len(self.msgs):
            self.i += 1
            return self.msgs[self.i - 1]
        return None

    def send(self, msg, timeout=None):
        pass


def run_python(protocol, frames) -> float:
    msgs = [Frame(fid, data, True, True) for fid, data in frames]
    bus = _ListBus(msgs)
    node = ActuatorNode(Endpoint(bus), protocol, protocol.SYNC.cycle_time_s)
    poll = node.endpoint.poll
    t0 = time.perf_counter()
    while bus.i < len(msgs):
        poll(0.0)
    dt = time.perf_counter() - t0
    assert node.state == 3, f"the Python node ended {node.state!r}"
    return dt


def run_c(frames) -> float:
    node = fw.ActuatorNode()
    node.boot()
    batch = node.batch(frames)
    t0 = time.perf_counter()
    node.feed(batch)
    dt = time.perf_counter() - t0
    assert node.state == 3, f"the C node ended in state {node.state}"
    return dt


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_record_option(ap)
    ap.add_argument("--cycles", type=int, default=20000)
    ap.add_argument("--repeat", type=int, default=5, help="best of N runs")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    fw.build()
    protocol = load_protocol()
    rows = []
    for case, wall in (("free air", False), ("wall contact", True)):
        frames = cycle_frames(protocol, args.cycles, wall)
        py = min(run_python(protocol, frames) for _ in range(args.repeat)) / args.cycles
        c = min(run_c(frames) for _ in range(args.repeat)) / args.cycles
        rows.append({"case": case, "python_us": py * 1e6, "c_us": c * 1e6, "ratio": py / c})
    if args.json:
        print(json.dumps({"cycles": args.cycles, "rows": rows}, indent=1))
    else:
        print(f"actuator node cost per 1 ms cycle ({args.cycles} cycles, best of {args.repeat}; "
              "no bus I/O)")
        print(f"{'case':<14} {'Python sim_ecu':>15} {'C firmware':>12} {'ratio':>8}")
        for r in rows:
            print(f"{r['case']:<14} {r['python_us']:>12.1f} us {r['c_us']:>9.2f} us {r['ratio']:>7.0f}x")
    return 0


if __name__ == "__main__":
    sys.exit(results_page.main(main, "bench_firmware"))
