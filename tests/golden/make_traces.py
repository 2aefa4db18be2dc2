"""Write the golden traces: each impedance mode with the step, reach and strike operators.

Run only when a change is meant to change what the bench computes (a model, a
law, a DBC scale), and say so in the commit::

    python tests/golden/make_traces.py tests/golden/traces.npz

``tests/test_golden.py`` compares every run with these bit for bit.
"""

from __future__ import annotations

import sys

import numpy as np

from dyrac.harness.config import load_config
from dyrac.harness.rig import SimRig
from dyrac.loop.trace import COLUMNS, Trace

MODES = ("H", "L", "A")
OPERATORS = ("step", "reach", "strike")
SECONDS = 2.0


def case_config(mode: str, operator: str) -> dict:
    over = {"impedance.mode": mode, "operator.profile": operator}
    if operator == "strike":  # the dynamic task: a wall at the target
        over.update({"environment.wall_enabled": True, "environment.wall_position": 0.3})
    return load_config(None, over)


def run_case(mode: str, operator: str) -> np.ndarray:
    cfg = case_config(mode, operator)
    trace = Trace()
    with SimRig(cfg) as rig:
        rig.run(cfg, SECONDS, trace=trace)
    return trace.array()


def main(path: str) -> None:
    out = {f"{m}_{o}": run_case(m, o) for m in MODES for o in OPERATORS}
    np.savez_compressed(path, columns=np.array(COLUMNS), **out)


if __name__ == "__main__":
    main(sys.argv[1])
