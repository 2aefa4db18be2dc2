"""Benchmarks of the core harness, measured side by side in one run.

Prints, on this machine and now (the machines are shared: read ratios, not
absolute times):

* encode and decode time per message: the project's compiled codec vs
  cantools' ``encode_message`` / ``decode_message`` with default options,
  and the ratio (target: >= 5x for encode + decode);
* the controller's update time;
* the lockstep real-time factor of the in-process bench (``dyrac sim``'s
  main job, trace recorded), per mode (target: >= 20x).

Run: ``python benchmarks/bench_core.py [--seconds 10] [--json]``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time


from dyrac.dbc import load_protocol
from dyrac.harness.rig import SimRig
from dyrac.harness.parts import make_controller
from dyrac.harness.config import load_config
from dyrac.loop.controller import Measurements
from dyrac.loop.impedance import MODES
from dyrac.loop.trace import Trace

import results_page  # benchmarks/results_page.py: --record
from results_page import add_record_option


def best_of(fn, number: int, repeat: int = 5) -> float:
    """Best per-call time in seconds over ``repeat`` batches of ``number`` calls."""
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        for _ in range(number):
            fn()
        best = min(best, (time.perf_counter() - t0) / number)
    return best


def sample_values(codec) -> tuple:
    return tuple(0.5 * (s.minimum + s.maximum) + 0.123 * (s.maximum - s.minimum) * 0.5
                 if s.scale != 1 else int(s.minimum) for s in codec.signals)


def bench_codec(n: int) -> list[dict]:
    protocol = load_protocol()
    db = protocol.database
    rows = []
    for codec in protocol.messages:
        values = sample_values(codec)
        data = codec.encode(7, *values)
        named = {"CRC": data[0] | (data[1] << 8), "Counter": 7}
        if codec.fresh:
            named["SyncCycle"] = 0
        named.update(dict(zip(codec.signal_names, values)))
        frame_id = codec.frame_id
        enc = codec.encode
        dec = codec.decode
        ours_enc = best_of(lambda: enc(7, *values), n)
        ours_dec = best_of(lambda: dec(data), n)
        ct_enc = best_of(lambda: db.encode_message(frame_id, named), max(1, n // 5))
        ct_dec = best_of(lambda: db.decode_message(frame_id, data), max(1, n // 5))
        rows.append({"message": codec.name, "ours_encode_us": ours_enc * 1e6,
                     "ours_decode_us": ours_dec * 1e6, "cantools_encode_us": ct_enc * 1e6,
                     "cantools_decode_us": ct_dec * 1e6,
                     "speedup": (ct_enc + ct_dec) / (ours_enc + ours_dec)})
    return rows


def bench_controller(n: int) -> dict:
    cfg = load_config()
    out = {}
    for mode in MODES:
        ctl = make_controller(cfg, mode)
        m = Measurements(0.1, 2.5, 0.4, 0.09, 0.08, 2.0, 0.5, 50.0, 0.3)
        s = ctl.initial_state(m)
        out[mode] = best_of(lambda: ctl.update(s, m, 1.0, 0.001), n) * 1e6
    return out


def bench_lockstep(seconds: float, repeat: int) -> dict:
    """Best and median of ``repeat`` runs per mode (the machine is shared: the best run is
    the one least disturbed by other work)."""
    cfg = load_config()
    out = {}
    for mode in MODES:
        walls = []
        for _ in range(repeat):
            with SimRig(cfg) as rig:
                result = rig.run(cfg, seconds, mode=mode, trace=Trace())
            walls.append(result.wall_time_s)
        walls.sort()
        best, median = walls[0], walls[len(walls) // 2]
        out[mode] = {"cycles": result.cycles, "runs": repeat,
                     "realtime_factor": result.sim_time_s / best,
                     "realtime_factor_median": result.sim_time_s / median,
                     "us_per_cycle": best / result.cycles * 1e6}
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_record_option(ap)
    ap.add_argument("--seconds", type=float, default=5.0, help="simulated seconds per run")
    ap.add_argument("--repeat", type=int, default=3, help="lockstep runs per mode")
    ap.add_argument("--calls", type=int, default=20000, help="calls per timing batch")
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = ap.parse_args()
    codec = bench_codec(args.calls)
    ctl = bench_controller(args.calls)
    lock = bench_lockstep(args.seconds, args.repeat)
    total_ours = sum(r["ours_encode_us"] + r["ours_decode_us"] for r in codec)
    total_ct = sum(r["cantools_encode_us"] + r["cantools_decode_us"] for r in codec)
    result = {"codec": codec, "codec_speedup_all_messages": total_ct / total_ours,
              "codec_speedup_min": min(r["speedup"] for r in codec),
              "controller_update_us": ctl, "lockstep": lock}
    if args.json:
        print(json.dumps(result, indent=2))
        return 0
    print("codec, per message (us)        ours enc  ours dec  cantools enc  cantools dec  speed-up")
    for r in codec:
        print(f"  {r['message']:<28}{r['ours_encode_us']:8.2f}  {r['ours_decode_us']:8.2f}  "
              f"{r['cantools_encode_us']:12.2f}  {r['cantools_decode_us']:12.2f}  {r['speedup']:7.1f}x")
    print(f"  encode+decode speed-up: {result['codec_speedup_all_messages']:.1f}x over all messages, "
          f"{result['codec_speedup_min']:.1f}x for the least (target >= 5x)")
    print("controller update (us):  " + "  ".join(f"{m} {v:.2f}" for m, v in ctl.items()))
    print(f"lockstep, {args.seconds:g} s simulated, best (median) of {args.repeat} runs per mode, "
          "trace on (target >= 20x real time):")
    for m, r in lock.items():
        print(f"  mode {m}: {r['realtime_factor']:6.1f}x ({r['realtime_factor_median']:.1f}x) real time, "
              f"{r['us_per_cycle']:6.1f} us/cycle")
    return 0


if __name__ == "__main__":
    sys.exit(results_page.main(main, "bench_core"))
