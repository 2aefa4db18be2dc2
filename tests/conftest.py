"""Shared fixtures. Every test must leave no in-process bus channel open."""

from __future__ import annotations

import pytest

from dbc import load_protocol
from dyrac.config import load_config
from hal.inproc import open_channels


@pytest.fixture(autouse=True)
def no_leaked_buses():
    before = open_channels()
    yield
    leaked = {k: v for k, v in open_channels().items() if before.get(k) != v}
    assert not leaked, f"in-process bus channels left open: {leaked}"


@pytest.fixture(scope="session")
def protocol():
    return load_protocol()


@pytest.fixture
def cfg():
    return load_config()
