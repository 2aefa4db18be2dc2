"""The objects the lockstep cycle reads every millisecond keep few instance attributes.

CPython (3.11, the oldest Python the project runs on) keeps an instance's attributes inline,
behind keys shared by every instance of its class, for at most 29 of them; from the 30th on the
instance has an ordinary dictionary, and every attribute read or write and every method call in
the 1 kHz path goes through it instead of a fixed slot. Nothing in the code shows it, and the
instruction counts barely do: three objects of the cycle past the limit cost the lockstep bench
a few percent of its CPU time per cycle. So the objects of the cycle are counted here,
after a short run (attributes set later than ``__init__`` count too).
"""

from __future__ import annotations

import pytest

from dyrac.harness.config import load_config
from dyrac.harness.rig import SimRig

#: most instance attributes an object of the cycle may hold (the shared keys' limit is 29)
LIMIT = 29


@pytest.fixture(scope="module")
def rig_after_a_run():
    cfg = load_config()
    with SimRig(cfg) as rig:
        rig.run(cfg, 0.1, mode="A")
        yield rig


def test_the_cycles_objects_keep_their_attributes_inline(rig_after_a_run):
    rig = rig_after_a_run
    objects = {"BenchMaster": rig.master, "ActuatorNode": rig.actuator, "HandleNode": rig.handle,
               "actuator model": rig.actuator.model, "handle model": rig.handle.model}
    for name, ep in (("loop", rig.master.endpoint), ("actuator", rig.actuator.endpoint),
                     ("handle", rig.handle.endpoint)):
        objects[f"{name} endpoint"] = ep
        objects[f"{name} bus"] = ep.bus
    over = {name: len(vars(obj)) for name, obj in objects.items() if len(vars(obj)) > LIMIT}
    assert not over, (f"instance attributes beyond {LIMIT} (group the ones the cycle does not "
                      f"read into one object): {over}")
