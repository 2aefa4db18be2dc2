"""Latency and jitter over SocketCAN: the bench's cycle with the sim nodes in another process.

Starts ``dyrac sim-ecu`` on vcan0 (every simulated node, own process), then
runs the real-time loop against it for a few seconds and prints:

* SYNC -> last state frame round trip (kernel receive timestamps of the
  loop's socket), p50 / p99 / max;
* the loop's period and wake-up lateness, p50 / p99 / max, and overruns;
* missing inputs (cycles where a state frame came after the read deadline);
* with ``--kills N``: N times, a lockstep ``dyrac run`` SIGKILLed mid-motion, and the time
  from its last SYNC to the actuator's FAULT (SYNC_LOST) on the bus, with the node's default
  SYNC supervision (10 ms): kernel receive timestamps of a listener socket (target: 25 ms at
  most; tests/test_vcan.py checks the behaviour, this figure needs real time).

Only meaningful where vcan is native: inside a guest kernel (scripts/vcan-guest
without host vcan) timing is not real time, and the script says so next to
the figures. Run: ``python benchmarks/bench_vcan.py [--seconds 5] [--channel vcan0] [--kills 3]``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import time


import numpy as np

from dyrac.harness.rig import BusRig
from dyrac.harness.parts import protocol_from
from dyrac.harness.config import load_config

import results_page  # benchmarks/results_page.py: --record
from results_page import add_record_option


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_record_option(ap)
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--channel", default="vcan0")
    ap.add_argument("--kills", type=int, default=0, metavar="N",
                    help="also kill a lockstep loop N times and time the actuator's FAULT")
    args = ap.parse_args()
    if not os.path.exists(f"/sys/class/net/{args.channel}"):
        print(f"bench_vcan: {args.channel} does not exist (run through scripts/vcan-guest, or "
              "`ip link add dev vcan0 type vcan && ip link set vcan0 mtu 72 up`)", file=sys.stderr)
        return 2
    guest = os.environ.get("DYRAC_VCAN_GUEST") == "1"
    ecu = subprocess.Popen([sys.executable, "-m", "dyrac.cli.main", "sim-ecu", "--interface",
                            "socketcan", "--channel", args.channel, "--relaxed-timing", "--sync-timeout", "5"],
                           stderr=subprocess.PIPE, text=True)
    ecu.stderr.readline()
    cfg = load_config(overrides={"bus.interface": "socketcan", "bus.channel": args.channel,
                                 "loop.stale_cycles": 10000, "actuator.watchdog_timeout": 5.0,
                                 "handle.watchdog_timeout": 5.0, "safety.relaxed_timing": True})
    protocol_from(cfg)
    rtt: list[float] = []
    observed = {}

    def observer(loop) -> None:
        # instruments the master's sync and read (a benchmark's probe, not a listener): measures
        # SYNC -> last state frame per cycle from the loop's own kernel timestamps
        master = loop.master
        real_sync, real_read = master.sync, master.read

        def sync(cycle):
            observed["t_sync"] = time.time()
            real_sync(cycle)

        def read(cycle, *args):
            reading = real_read(cycle, *args)
            if not reading.missing:
                last = max(rx.timestamp for rx in master.cyclic_inputs)
                rtt.append(last - observed["t_sync"])
            return reading

        master.sync, master.read = sync, read

    try:
        with BusRig(cfg, realtime=True) as rig:
            result = rig.run(cfg, args.seconds, observer=observer)
    finally:
        ecu.terminate()
        ecu.wait(10)
    t = result.timing
    r = np.array(rtt) * 1e6
    note = "  (guest kernel: not real time, figures are not the bench's)" if guest else ""
    print(f"vcan {args.channel}, {result.cycles} cycles in real time{note}")
    if len(r):
        print(f"  SYNC -> last state frame: p50 {np.percentile(r, 50):.0f} us, "
              f"p99 {np.percentile(r, 99):.0f} us, max {r.max():.0f} us ({len(r)} complete cycles)")
    print(f"  period: p50 {t.period_p50 * 1e6:.0f} us, p99 {t.period_p99 * 1e6:.0f} us, "
          f"max {t.period_max * 1e6:.0f} us; lateness p99 {t.lateness_p99 * 1e6:.0f} us, "
          f"max {t.lateness_max * 1e6:.0f} us; overruns {t.overruns}")
    print(f"  missing inputs: {result.missing_inputs}")
    if args.kills > 0:
        got = [kill_latency(args.channel) for _ in range(args.kills)]
        shown = ", ".join("faulted before the kill" if x is None else f"{x * 1e3:.1f} ms" for x in got)
        print(f"  loop killed -> actuator FAULT (SYNC supervision 10 ms): {shown} (target <= 25 ms)")
    return 0


def kill_latency(channel: str) -> float | None:
    """SIGKILL a lockstep ``dyrac run`` mid-motion: s from its last SYNC to the actuator's FAULT.

    None when the node faulted before the kill (a stall longer than its SYNC supervision).
    """
    import can

    from dyrac.dbc import NodeState, load_protocol

    protocol = load_protocol()
    codec = protocol.ACTUATOR_STATUS
    sync_id, status_id = protocol.SYNC.frame_id, codec.frame_id
    dyrac = [sys.executable, "-m", "dyrac.cli.main"]
    listener = can.Bus(interface="socketcan", channel=channel, fd=True, can_filters=[
        {"can_id": i, "can_mask": 0x7FF, "extended": False} for i in (sync_id, status_id)])
    nodes = [subprocess.Popen(dyrac + ["sim-ecu", "--interface", "socketcan", "--channel", channel,
                                       *extra], stderr=subprocess.PIPE, text=True)
             for extra in (["--node", "actuator"], ["--node", "handle", "--relaxed-timing", "--sync-timeout", "5"])]
    for n in nodes:
        n.stderr.readline()
    loop = subprocess.Popen(dyrac + ["run", "--interface", "socketcan", "--channel", channel,
                                     "--clock", "lockstep", "--duration", "60"],
                            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        enabled, syncs, last_sync = False, 0, None
        while syncs < 1000:
            m = listener.recv(1.0)
            if m is None:
                continue
            if m.arbitration_id == sync_id:
                last_sync, syncs = m.timestamp, syncs + enabled
            else:
                state = codec.decode(bytes(m.data))[0]
                if state == NodeState.FAULT:
                    return None
                enabled = enabled or state == NodeState.ENABLED
        loop.kill()
        loop.wait()
        while True:
            m = listener.recv(5.0)
            if m is None:
                return None
            if m.arbitration_id == sync_id:
                last_sync = m.timestamp
            elif codec.decode(bytes(m.data))[0] == NodeState.FAULT:
                return m.timestamp - last_sync
    finally:
        if loop.poll() is None:
            loop.kill()
            loop.wait()
        for n in nodes:
            n.terminate()
            n.wait(10)
        listener.shutdown()


if __name__ == "__main__":
    sys.exit(results_page.main(main, "bench_vcan"))
