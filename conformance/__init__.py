"""A black-box conformance suite of one bench node over the bus (``dyrac conformance``).

:mod:`.tester` drives the node as the loop would and as faults would;
:mod:`.suite` holds the named checks, each with a verdict and its measured
figure; :mod:`.report` prints them and writes JUnit XML. The suite judges
frames only, so it runs unchanged against the simulated nodes in this process
(:mod:`.sim`, lockstep), a ``dyrac sim-ecu`` process, or a device. :mod:`.mutants`
holds deliberately broken simulated nodes that the suite must fail.
"""

from .suite import CheckResult, Suite, SuiteSettings, run_suite
from .tester import NODES, NodeSilent, Tester, TesterSettings

__all__ = ["CheckResult", "NODES", "NodeSilent", "Suite", "SuiteSettings", "Tester", "TesterSettings",
           "run_suite"]
