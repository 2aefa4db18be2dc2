"""A simulated node as the device under test, in this process (lockstep, no threads).

The node gets its own in-process bus on a private channel; the tester gets
another on the same channel. The tester's ``pump`` lets the node take what
was sent (as ``SimRig`` services its nodes right after SYNC). This is the
only place the conformance package builds simulated nodes; the suite that
judges them sees only the bus.

The harness also owns the node's own clock (:meth:`SimNode.tick`, what SYNC
supervision and the idle heartbeat count): one SYNC period passes on it per
tester cycle, and :meth:`SimTarget.advance` lets time pass with no SYNC at all.
Built with ``powered=False``, the node does not exist until
:meth:`SimTarget.power_on`, so the tester hears its boot from the first frame.
"""

from __future__ import annotations

import itertools
from typing import Any

import can

from dyrac.hal.bus import BusConfig, open_bus
from dyrac.hal.endpoint import Endpoint
from dyrac.harness.parts import actuator_node, handle_node, make_operator_from, protocol_from
from dyrac.sim_ecu.actuator import ActuatorNode
from dyrac.sim_ecu.handle import HandleNode

from .mutants import Mutant

_unique = itertools.count()


class SimTarget:
    """One simulated node (``kind`` "actuator" or "handle"), or a mutant of it, on a private bus."""

    def __init__(self, kind: str, cfg: dict[str, Any], mutant: Mutant | None = None,
                 powered: bool = True) -> None:
        if mutant is not None and mutant.node != kind:
            raise ValueError(f"mutant {mutant.name} is a {mutant.node}, not a {kind}")
        self.kind, self.cfg, self.mutant = kind, cfg, mutant
        self.protocol = protocol_from(cfg)
        self._bc = BusConfig(interface="inproc", channel=f"conformance-{next(_unique)}")
        self.buses: list[can.BusABC] = []
        self.tester_bus = open_bus(self._bc)  # first: it hears the node's boot
        self.buses.append(self.tester_bus)
        self.clock = 0.0  #: s, the node's own clock
        self.node: Any = None
        if powered:
            self.power_on()

    def power_on(self) -> None:
        """Build (boot) the node: it announces itself on the bus at once."""
        if self.node is not None:
            return
        node_bus = open_bus(self._bc)
        self.buses.append(node_bus)
        ep = Endpoint(node_bus, self.cfg["bus"]["max_delta_counter"], self.kind)
        m = self.mutant
        if self.kind == "actuator":
            self.node = actuator_node(ep, self.protocol, self.cfg,
                                      node_class=m.cls if m else ActuatorNode)
        else:
            self.node = handle_node(ep, self.protocol, self.cfg, make_operator_from(self.cfg, "hold"),
                                    node_class=m.cls if m else HandleNode)
        ep.install_filters()
        self.node.tick(self.clock)

    def pump(self) -> None:
        """Let the node take what was sent, at the present reading of its clock."""
        if self.node is not None:
            self.node.endpoint.poll(0.0)
            self.node.tick(self.clock)

    def advance(self, seconds: float) -> None:
        """Let ``seconds`` pass on the node's own clock (no frame sent)."""
        self.clock += seconds
        self.pump()

    def now(self) -> float:
        return self.clock

    def close(self) -> None:
        for b in self.buses:
            b.shutdown()
        self.buses = []

    def __enter__(self) -> "SimTarget":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_against_sim(kind: str, cfg: dict[str, Any], mutant: Mutant | None = None,
                    suite_settings: Any = None) -> list[Any]:
    """The whole suite against one simulated node (or mutant) in this process."""
    from .suite import SuiteSettings, run_suite
    from .tester import Tester, TesterSettings

    with SimTarget(kind, cfg, mutant, powered=False) as target:
        tester = Tester(target.protocol, target.tester_bus, kind,
                        TesterSettings(max_delta=cfg["bus"]["max_delta_counter"]), harness=target)
        return run_suite(tester, suite_settings or SuiteSettings())


def mutation_table(cfg: dict[str, Any], mutants: tuple[Mutant, ...] | None = None) -> list[dict[str, Any]]:
    """Run the suite against every mutant: per mutant, whether the check meant for it failed."""
    from .mutants import MUTANTS

    rows = []
    for m in mutants or MUTANTS:
        results = run_against_sim(m.node, cfg, m)
        failed = [r.name for r in results if not r.passed and not r.skipped]
        rows.append({"mutant": m.name, "node": m.node, "defect": m.what, "meant": m.meant,
                     "killed": any(n.startswith(m.meant) for n in failed), "failed": failed})
    return rows
