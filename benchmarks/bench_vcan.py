"""Latency and jitter over SocketCAN: the bench's cycle with the sim nodes in another process.

Starts ``dyrac sim-ecu`` on vcan0 (every simulated node, own process), then
runs the real-time loop against it for a few seconds and prints:

* SYNC -> last state frame round trip (kernel receive timestamps of the
  loop's socket), p50 / p99 / max;
* the loop's period and wake-up lateness, p50 / p99 / max, and overruns;
* missing inputs (cycles where a state frame came after the read deadline).

Only meaningful where vcan is native: inside a guest kernel (scripts/vcan-guest
without host vcan) timing is not real time, and the script says so next to
the figures. Run: ``python benchmarks/bench_vcan.py [--seconds 5] [--channel vcan0]``.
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
    args = ap.parse_args()
    if not os.path.exists(f"/sys/class/net/{args.channel}"):
        print(f"bench_vcan: {args.channel} does not exist (run through scripts/vcan-guest, or "
              "`ip link add dev vcan0 type vcan && ip link set vcan0 mtu 72 up`)", file=sys.stderr)
        return 2
    guest = os.environ.get("DYRAC_VCAN_GUEST") == "1"
    ecu = subprocess.Popen([sys.executable, "-m", "dyrac.cli.main", "sim-ecu", "--interface",
                            "socketcan", "--channel", args.channel, "--sync-timeout", "5"],
                           stderr=subprocess.PIPE, text=True)
    ecu.stderr.readline()
    cfg = load_config(overrides={"bus.interface": "socketcan", "bus.channel": args.channel,
                                 "loop.stale_cycles": 10000, "actuator.watchdog_timeout": 5.0,
                                 "handle.watchdog_timeout": 5.0})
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

        def read(cycle, timeout=0.0):
            reading = real_read(cycle, timeout)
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
    return 0


if __name__ == "__main__":
    sys.exit(results_page.main(main, "bench_vcan"))
