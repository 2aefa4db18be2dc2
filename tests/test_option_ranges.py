"""Every numeric option has a range that says what it is for (dyrac/cli/common.py ``Range``).

The parsers are walked: a number-taking option that is not a :class:`Range` (or one of the few
converters listed below with their own bounds) fails the first test. Each range is then probed
just outside both ends, with NaN, infinities, a 5000-digit number and 1e-300: each is refused in
one line naming the option, what it is for and its range (exit 2), before anything runs.
"""

from __future__ import annotations

import argparse

import pytest

from dyrac.cli.common import Range
from dyrac.cli.main import build_parser, main

#: converters with bounds of their own, and where they are tested
OWN_BOUNDS = {
    "_size": "tests/test_option_ranges.py::test_log_part_sizes",
    "seed_arg": "a whole number >= 0 (numpy's seeds); tests/test_experiment.py",
    "seeds_arg": "a list or range of seed_arg, at least two; tests/test_fit.py",
    "_bus_kwarg": "python-can's KEY=VALUE casting; tests/test_bus_options.py",
}
#: a node's stated figures, judged against the protocol's envelope by the conformance command
ENVELOPE = {("conformance", "--deadline"), ("conformance", "--watchdog-timeout"),
            ("conformance", "--safe-stiffness")}


def _parsers() -> dict[str, argparse.ArgumentParser]:
    p = build_parser()
    sub = next(a for a in p._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _ranges() -> list[tuple[str, str, Range]]:
    out = []
    for command, parser in _parsers().items():
        for a in parser._actions:
            if isinstance(a.type, Range):
                out.append((command, a.option_strings[-1], a.type))
    return out


def test_every_number_option_has_a_range():
    loose = []
    for command, parser in _parsers().items():
        for a in parser._actions:
            if a.type is None or a.type is str or isinstance(a.type, Range):
                continue
            name = a.option_strings[-1] if a.option_strings else a.dest
            if getattr(a.type, "__name__", "") in OWN_BOUNDS or (command, name) in ENVELOPE:
                continue
            loose.append(f"{command} {name} ({getattr(a.type, '__name__', a.type)})")
    assert not loose, f"number options without a range: {loose}"
    assert len(_ranges()) >= 30


def _probes(r: Range) -> list[str]:
    below = r.lo if r.lo_open else (r.lo - 1 if r.kind is int else r.lo - abs(r.lo) * 0.5 - 1e-3)
    above = r.hi + 1 if r.kind is int else r.hi * 10 + 1
    probes = [repr(below), repr(above), "nan", "inf", "-inf", "1" + "0" * 5000, "1e400"]
    if r.kind is float and r.lo >= 0:
        probes.append("1e-300" if r.lo > 0 else "-1e-300")  # below the range by a hair
    if r.zero and 0 in (below,):
        probes.remove(repr(below))
    return probes


@pytest.mark.parametrize("command,option,r", _ranges(), ids=lambda x: x if isinstance(x, str) else "")
def test_each_range_refuses_what_is_outside(command, option, r, capsys):
    for value in _probes(r):
        if r.zero and value in ("0", "0.0", "-0.0"):
            continue
        code = main([command, f"{option}={value}"])
        err = capsys.readouterr().err
        assert code == 2, (command, option, value, err)
        lines = err.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith(f"dyrac {command}: error: {option} must be "), err
        assert r.what in lines[0] and f"{r.hi:g}" in lines[0], err


def test_each_range_takes_its_own_ends():
    for command, option, r in _ranges():
        for v in ([r.hi] if r.lo_open else [r.lo, r.hi]):
            assert r(str(v)) == v, (command, option, v)
        if r.lo_open:
            assert r(repr(r.lo + (1 if r.kind is int else 1e-9))) > r.lo
        if r.zero:
            assert r("0") == 0


def test_the_probes_named_in_the_edges_issue(capsys):
    """The values that once ran for ever or exhausted memory."""
    for argv, text in [(["sweep", "--search", "100000000"], "random points per law"),
                       (["replay", "x.log", "--speed", "1e-300"], "times the log's own pace"),
                       (["sim", "--telemetry-interval", "1e-9"], "seconds between telemetry batches"),
                       (["run", "--cpus", "0-100000000", "-i", "virtual", "-c", "x"], "CPU numbers are 0 to 1023"),
                       (["sim", "--log", "x.log", "--log-max-size", "1"], "from 64K to 1024G")]:
        assert main(argv) == 2
        err = capsys.readouterr().err
        assert text in err and len(err.strip().splitlines()) == 1, err


def test_log_part_sizes(capsys):
    for size, ok in (("0", True), ("64K", True), ("100M", True), ("1024G", True), ("63K", False),
                     ("1025G", False), ("-1", False)):
        from dyrac.cli.common import _size

        try:
            _size(size)
            took = True
        except Exception:
            took = False
        assert took == ok, size


@pytest.mark.slow
def test_worker_pools_never_exceed_the_work(tmp_path, monkeypatch):
    """--jobs 4 for one participant starts one worker, not four."""
    import multiprocessing

    from dyrac.experiment.runs import study

    sizes = []
    real = multiprocessing.get_context

    class Ctx:
        def __init__(self, ctx):
            self._ctx = ctx

        def Pool(self, n, *a, **k):  # noqa: N802 (multiprocessing's name)
            sizes.append(n)
            return self._ctx.Pool(n, *a, **k)

        def __getattr__(self, name):
            return getattr(self._ctx, name)

    monkeypatch.setattr(study.multiprocessing, "get_context", lambda m=None: Ctx(real(m)))
    assert main(["experiment", "--out", str(tmp_path / "s"), "--participants", "1", "--jobs", "4",
                 "--phases", "reference", "--trials-per-block", "2", "--quiet"]) == 0
    assert sizes and max(sizes) == 1, sizes


def test_an_unforeseen_error_is_one_line_and_status_70(monkeypatch, capsys):
    """No traceback from the first instruction: a defect deep inside is still one line."""
    from dyrac.cli import busload

    def broken(args):
        raise RuntimeError("a defect\nwith a second line")

    monkeypatch.setattr(busload, "run", broken)
    from dyrac.cli import main as main_module

    main_module._parsers.clear()
    try:
        assert main(["busload"]) == 70
    finally:
        main_module._parsers.clear()
    err = capsys.readouterr().err
    assert err == "dyrac busload: internal error: RuntimeError: a defect (DYRAC_TRACEBACK=1 shows where)\n"
