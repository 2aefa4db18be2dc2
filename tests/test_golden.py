"""The same inputs give the same trace, bit for bit (golden traces in tests/golden/)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dyrac.loop.trace import COLUMNS

from .golden.make_traces import MODES, OPERATORS, run_case

GOLDEN = np.load(Path(__file__).with_name("golden") / "traces.npz")


def test_golden_columns_are_the_trace_columns():
    assert tuple(GOLDEN["columns"]) == COLUMNS


@pytest.mark.parametrize("operator", OPERATORS)
@pytest.mark.parametrize("mode", MODES)
@pytest.mark.slow
def test_trace_equals_golden_bit_for_bit(mode, operator):
    want = GOLDEN[f"{mode}_{operator}"]
    got = run_case(mode, operator)
    assert got.shape == want.shape
    diff = np.flatnonzero((got != want).any(axis=1))
    assert diff.size == 0, (f"{diff.size} rows differ, first at cycle {diff[0]}: "
                            f"{dict(zip(COLUMNS, got[diff[0]]))} vs {dict(zip(COLUMNS, want[diff[0]]))}")
