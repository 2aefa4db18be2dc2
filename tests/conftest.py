"""Shared fixtures. Every test must leave no in-process bus channel open."""

from __future__ import annotations

import pytest

from dyrac.dbc import load_protocol
from dyrac.harness.config import load_config
from dyrac.hal.inproc import open_channels


@pytest.fixture(autouse=True)
def no_leaked_buses():
    before = open_channels()
    yield
    leaked = {k: v for k, v in open_channels().items() if before.get(k) != v}
    assert not leaked, f"in-process bus channels left open: {leaked}"


@pytest.fixture(autouse=True)
def no_python_can_environment(monkeypatch):
    """python-can's CAN_* variables of the machine running the tests choose no bus here."""
    import os

    for name in list(os.environ):
        if name.startswith("CAN_INTERFACE") or name.startswith("CAN_CHANNEL") \
                or name.startswith("CAN_BITRATE") or name.startswith("CAN_CONFIG"):
            monkeypatch.delenv(name)


@pytest.fixture
def no_can_config_files(monkeypatch, tmp_path):
    """No python-can configuration file either (its files are under HOME and /etc)."""
    import can.util

    home = tmp_path / "home"
    home.mkdir()
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.setattr(can.util, "CONFIG_FILES", [str(home / ".canrc")])
    return home


@pytest.fixture(scope="session")
def protocol():
    return load_protocol()


@pytest.fixture
def cfg():
    return load_config()


def _vcan_available() -> str | None:
    """None when AF_CAN raw sockets work and vcan0/vcan1 exist, else why not."""
    import os
    import socket

    try:
        s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        s.close()
    except (AttributeError, OSError) as exc:
        return f"no AF_CAN sockets here ({exc})"
    for name in ("vcan0", "vcan1"):
        if not os.path.exists(f"/sys/class/net/{name}"):
            return f"{name} does not exist"
    return None


@pytest.fixture(scope="session")
def vcan():
    """The vcan tier's precondition. Skips with instructions, or fails under DYRAC_REQUIRE_VCAN=1."""
    import os

    why = _vcan_available()
    if why is not None:
        msg = (f"vcan tier: {why}; run it with `scripts/vcan-guest .venv/bin/python -m pytest -m vcan` "
               "(native vcan: `sudo modprobe vcan`, or a guest kernel otherwise)")
        if os.environ.get("DYRAC_REQUIRE_VCAN") == "1":
            pytest.fail(msg)
        pytest.skip(msg)
    return "vcan0"


# -- running the tiers (scripts/test) -----------------------------------------------------
def pytest_addoption(parser):
    parser.addoption("--shard", metavar="I/N", default=None,
                     help="run only part I of N of the selected tests (every N-th, from the I-th; "
                          "scripts/test runs the vcan tier's two parts in two guest kernels at once)")


def pytest_ignore_collect(collection_path, config):
    """With ``-m vcan`` (the vcan tier) a test file that never names vcan is not even imported.

    Every vcan test says so in its file (``pytest.mark.vcan`` or the ``vcan`` fixture):
    inside a guest kernel, importing the other test modules is most of the start.
    """
    if (config.getoption("markexpr") == "vcan" and collection_path.suffix == ".py"
            and collection_path.name.startswith("test_")):
        return True if "vcan" not in collection_path.read_text() else None
    return None


def pytest_collection_modifyitems(config, items):
    shard = config.getoption("shard")
    if not shard:
        return
    try:
        i, n = (int(x) for x in shard.split("/"))
        if not 1 <= i <= n:
            raise ValueError
    except ValueError:
        raise pytest.UsageError(f"--shard must be I/N with 1 <= I <= N, not {shard!r}") from None
    keep = items[i - 1::n]
    kept = {id(it) for it in keep}
    config.hook.pytest_deselected(items=[it for it in items if id(it) not in kept])
    items[:] = keep


@pytest.fixture(scope="session", autouse=True)
def fork_server(request, tmp_path_factory):
    """The vcan tier's ``dyrac`` processes forked from one server (tests/forkserver.py).

    Only with ``-m vcan`` (inside a guest kernel an import costs seconds), and not with
    ``DYRAC_FORKSERVER=0``; the tests' processes start through :class:`tests.forkserver.Popen`.
    """
    import os
    import subprocess
    import sys
    from pathlib import Path

    from . import forkserver

    if request.config.getoption("markexpr") != "vcan" or os.environ.get(forkserver.ENV) == "0":
        yield None
        return
    sock = tmp_path_factory.mktemp("forkserver") / "s"
    server = subprocess.Popen([sys.executable, "-m", "tests.forkserver", str(sock)], stdout=subprocess.PIPE,
                              text=True, cwd=Path(__file__).resolve().parents[1])
    line = server.stdout.readline()
    if line.strip() != "ready":
        server.kill()
        pytest.fail(f"the fork server did not start: {line}{server.communicate()[0]}")
    os.environ[forkserver.ENV] = str(sock)
    try:
        yield sock
    finally:
        del os.environ[forkserver.ENV]
        server.terminate()
        server.wait(30)
