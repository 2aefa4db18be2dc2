"""The study as configuration, in the loop, in simulation and on a bus: protocol, task, runs, resume."""

from __future__ import annotations

import csv
import json
import subprocess
import sys
import threading

import numpy as np
import pytest

from dyrac.harness.config import ConfigError, load_config
from dyrac.experiment.runs.lab_session import run_lab_session
from dyrac.experiment.participants.synthetic import Participant, SyntheticOperator, trial_rng
from dyrac.experiment.domain.study_protocol import PHASES, load_study_protocol
from dyrac.experiment.simulation.lockstep import run_block
from dyrac.experiment.domain.store import TRIAL_COLUMNS, load_trace, read_trials, trial_trace
from dyrac.experiment.runs.study import StudyOptions, run_simulated_study
from dyrac.experiment.domain.task import BlockTask
from dyrac.loop.trace import CycleRow

from .helpers import channel, serve_nodes

DYRAC = [sys.executable, "-m", "dyrac.cli.main"]


@pytest.fixture(scope="module")
def protocol():
    return load_study_protocol()


# -- the protocol ---------------------------------------------------------------------------
def test_paper_latin_square_groups_and_orders(protocol):
    # participant p: group ((p - 1) // 6) % 4 + 1, Latin-square row (p - 1) % 6
    assert [protocol.group_of(p) for p in (1, 6, 7, 13, 19, 24)] == [1, 1, 2, 3, 4, 4]
    train = [b.condition for b in protocol.blocks(1, ("training",))]
    assert train == ["PA", "PR", "PC", "DC", "DR", "DA"]  # row A: 3 1 2 5 4 6
    assert [b.condition for b in protocol.blocks(6, ("training",))] == ["PC", "DA", "PR", "DR", "PA", "DC"]
    # every row of the square holds each condition once, every column too
    rows = protocol.table("training")["latin_square"]
    for row in rows:
        assert sorted(row) == sorted(["PR", "PC", "PA", "DR", "DC", "DA"])
    for col in zip(*rows):
        assert len(set(col)) == 6
    ref1 = [b.condition for b in protocol.blocks(1, ("reference",))]
    ref3 = [b.condition for b in protocol.blocks(13, ("reference",))]
    assert ref1 == ["PR", "PC", "PA", "DR", "DC", "DA"]
    assert ref3 == ["PR", "PC", "DA", "DR", "DC", "PA"]  # groups 3, 4 swap PA and DA


def test_blocks_trials_targets_and_modes(protocol):
    plan = protocol.blocks(1)
    phases = [b.phase for b in plan]
    assert phases == ["familiarization"] * 3 + ["training"] * 6 + ["reference"] * 6 + ["task_switch"] * 20
    fam = plan[:3]
    assert [(b.condition, b.mode, b.task, b.duration) for b in fam] == [
        ("FH", "H", "free", 120.0), ("FL", "L", "free", 120.0), ("FA", "A", "free", 120.0)]
    modes = {b.condition: b.mode for b in plan if b.phase == "reference"}
    assert modes == {"PR": "H", "PC": "L", "PA": "A", "DR": "L", "DC": "H", "DA": "A"}
    ref = [b for b in plan if b.phase == "reference"]
    for b in ref:
        assert b.trials == 20
        t = np.array(b.targets)
        assert t.min() == pytest.approx(-0.42) and t.max() == pytest.approx(0.5)
        spread = sorted(set(np.round(t[::2], 4)) - {-0.42})
        assert spread == pytest.approx(np.linspace(-0.1789, 0.5, 9), abs=1e-4)
        if b.task == "precision":
            assert sum(b.counted) == 10
            steps = np.abs(np.diff(np.concatenate([[0.0], t])))
            assert np.allclose(steps[1::2], 0.3, atol=1e-3)  # every second trial, 0.3 rad
        else:
            assert all(b.counted)
    sw = [b for b in plan if b.phase == "task_switch"]
    assert sorted(b.condition for b in sw) == ["DA"] * 10 + ["PA"] * 10
    assert all(b.trials == 2 and abs(abs(b.targets[1] - b.targets[0]) - 0.3) < 1e-3 for b in sw)
    # training and reference use different orders of the same positions
    tr = [b for b in plan if b.phase == "training"][0].targets
    assert tr != ref[0].targets and sorted(tr) == sorted(ref[0].targets)
    short = protocol.blocks(1, ("reference",), trials_per_block=4)
    assert all(b.trials == 4 for b in short)


def test_protocol_errors_are_one_line(tmp_path):
    bad = tmp_path / "p.toml"
    bad.write_text("[reference]\ntargets = [0.0, 0.1]\ntrials = 2\n")
    with pytest.raises(ConfigError, match=r"reference.targets\[1\]: a counted \(even\) trial must lie 0.3"):
        load_study_protocol(bad)
    bad.write_text("[precision]\nbands = 1\n")
    with pytest.raises(ConfigError, match="precision.bands: unknown key"):
        load_study_protocol(bad)
    bad.write_text("[training]\nlatin_square = [['PR', 'XX']]\n")
    with pytest.raises(ConfigError, match="unknown condition 'XX'"):
        load_study_protocol(bad)
    with pytest.raises(ConfigError, match="no such protocol file"):
        load_study_protocol(tmp_path / "missing.toml")


# -- the task in the loop, on hand-made rows -------------------------------------------------
def rows_of(t, handle, tool, hv=None, tv=None):
    zero = CycleRow(*([0.0] * len(CycleRow._fields)))
    for k in range(len(t)):
        yield zero._replace(t=t[k], handle_pos=handle[k], tool_pos=tool[k],
                            handle_vel=0.0 if hv is None else hv[k],
                            tool_vel=0.0 if tv is None else tv[k])


def test_precision_block_script_events_and_measures(protocol):
    spec = protocol.blocks(1, ("reference",), trials_per_block=2)[0]  # PR, targets -0.0092, 0.2908
    events = []
    task = BlockTask(spec, protocol, lambda *a: None, listeners=[events.append])
    t = np.arange(0, 6000) * 0.001
    # an ideal operator: 0.3 s after each jump, a 0.2 s ramp to the target
    x = np.zeros_like(t)
    prev = 0.0
    for i, target in enumerate(spec.targets):
        tj = 0.5 + 2.0 * i
        x = np.where(t >= tj + 0.3, np.clip(prev + (target - prev) * (t - tj - 0.3) / 0.2,
                                            min(prev, target), max(prev, target)), x)
        prev = target
    for row in rows_of(t, x, x):
        task.on_cycle(row)
        if task.done():
            break
    assert task.done() and task.error is None
    kinds = [e.kind for e in events]
    assert kinds == ["block_start", "target", "target", "result", "result", "block_end"] or \
        kinds == ["block_start", "target", "result", "target", "result", "block_end"]
    r1, r2 = task.records
    assert (r1.t_start, r2.t_start) == pytest.approx((0.5, 2.5))
    assert not r1.counted and r2.counted
    assert r1.note == "no movement"  # a 9 mrad step is below the 0.03 rad threshold
    assert r2.settled and r2.dead_time == pytest.approx(0.3 + 0.2 * 0.03 / 0.3, abs=2e-3)
    assert r2.travel_time == pytest.approx(0.2 * 0.24 / 0.3 + 0.001, abs=2e-3)
    assert "travel time" in events[-2].text and events[-2].record is r2


def test_dynamic_block_script_wall_and_no_impact(protocol):
    spec = [b for b in protocol.blocks(1, ("reference",), trials_per_block=2) if b.condition == "DR"][0]
    walls, events = [], []
    task = BlockTask(spec, protocol, lambda pos, on: walls.append((pos, on)), listeners=[events.append])
    dy = protocol.dynamic
    target1 = spec.targets[0]
    start1 = target1 - dy["start_offset"]
    n = 20000
    t = np.arange(n) * 0.001
    tool = np.zeros(n)
    vel = np.zeros(n)
    # reach the start at 1 s; strike from 2 s at 5 rad/s into the wall; trial 2: never strikes
    tool[t >= 1.0] = start1
    hit = (t >= 2.0)
    tool[hit] = np.minimum(start1 + 5.0 * (t[hit] - 2.0), target1 + 0.001)
    vel[hit & (tool < target1)] = 5.0
    state = {"trial2": False}
    for row in rows_of(t, np.where(t < 0.5, 0.0, tool), tool, vel / 2, vel):
        if events and events[-1].kind == "start" and events[-1].trial == 2:
            state["trial2"] = True
        if state["trial2"]:
            row = row._replace(tool_pos=spec.targets[1] - dy["start_offset"], tool_vel=0.0)
        task.on_cycle(row)
        if task.done():
            break
    assert task.done() and task.error is None
    r1, r2 = task.records
    assert r1.impacted and r1.max_output_velocity == pytest.approx(5.0) and r1.gain == pytest.approx(2.0)
    assert not r2.impacted and r2.note == "no impact" and r2.max_output_velocity is None
    assert walls == [(target1, True), (target1, False), (spec.targets[1], True), (spec.targets[1], False)]
    kinds = [e.kind for e in events]
    assert kinds.count("strike") == 2 and kinds.count("result") == 2 and kinds[-1] == "block_end"


def test_task_errors_end_the_block_and_are_kept(protocol):
    spec = protocol.blocks(1, ("reference",), trials_per_block=2)[0]

    def boom(ev):
        if ev.kind == "target":
            raise RuntimeError("listener failed")

    task = BlockTask(spec, protocol, lambda *a: None, listeners=[boom])
    for row in rows_of(np.arange(0, 1000) * 0.001, np.zeros(1000), np.zeros(1000)):
        task.on_cycle(row)  # never raises
    assert task.done() and isinstance(task.error, RuntimeError)


# -- simulated blocks and studies ------------------------------------------------------------
@pytest.mark.slow
def test_simulated_blocks_are_deterministic_and_seeded(protocol):
    cfg = load_config()
    spec = protocol.blocks(2, ("reference",), trials_per_block=2)[3]  # DR
    person = Participant.draw(2, 5)
    a = run_block(cfg, protocol, spec, person, 5, record_trace=False).records
    b = run_block(cfg, protocol, spec, person, 5, record_trace=False).records
    c = run_block(cfg, protocol, spec, Participant.draw(2, 6), 6, record_trace=False).records
    assert a == b
    assert [r.max_output_velocity for r in a] != [r.max_output_velocity for r in c]
    assert all(r.impacted and r.max_output_velocity > 3.0 for r in a)
    assert Participant.draw(3, 1) != Participant.draw(4, 1)


def test_synthetic_participants_stay_in_their_ranges():
    from dyrac.experiment.participants.synthetic import POPULATION

    for p in range(1, 40):
        person = Participant.draw(p, 1)
        for name, (_, _, lo, hi) in POPULATION.items():
            assert lo <= getattr(person, name) <= hi


def _shown_a_target(person, protocol, trial=2, target=0.3):
    """A participant on a precision block, shown a target at t = 0 (after the block's start)."""
    op = SyntheticOperator(person, "precision", 0.01, 0.001, lambda k: trial_rng(1, 1, 2, 1, k))
    spec = protocol.blocks(1, ("reference",), trials_per_block=2)[0]

    class Ev:
        def __init__(self, kind, t, **kw):
            self.kind, self.t, self.task, self.trial = kind, t, "precision", kw.get("trial", 0)
            self.target, self.marker_position, self.tolerance = kw.get("target"), None, 0.03
            self.block = spec

    op.on_event(Ev("block_start", 0.0))
    op.segs, op.eye.nseg, op.eye.base = [], 0, 0.0  # the approach to zero is not looked at
    op.on_event(Ev("target", 0.0, trial=trial, target=target))
    return op, CycleRow(*([0.0] * len(CycleRow._fields)))


def test_synthetic_operator_reaches_with_a_reaction_time(protocol):
    op, row = _shown_a_target(Participant.draw(1, 1), protocol)
    xs = []
    for k in range(1500):
        t = k * 0.001
        xs.append(op.reference(t)[0])
        op.observe(row._replace(t=t, tool_pos=xs[-1]))
    xs = np.array(xs)
    start = np.argmax(np.abs(xs) > 1e-4) * 0.001
    assert 0.12 <= start <= 0.45  # a human reaction time
    assert abs(xs[-1] - 0.3) < 0.03  # on the target after corrections


def _planned_reach(person, protocol, trial=2, target=0.3):
    """The sub-movements a participant plans for one precision target: (t0, duration, displacement)."""
    op, row = _shown_a_target(person, protocol, trial, target)
    op.observe(row._replace(t=1.0))  # past the reaction time: the reach is planned
    return op.segs[:op.eye.nseg], op


def test_a_reach_is_a_primary_movement_then_a_slow_homing_phase(protocol):
    from dataclasses import replace

    person = replace(Participant.draw(1, 1), undershoot=0.2, homing_time=0.3, endpoint_cv=0.0)
    segs, op = _planned_reach(person, protocol)
    assert len(segs) == 2
    (t0, d0, x0), (t1, d1, x1) = segs
    assert x0 == pytest.approx(0.3 * 0.8) and x1 == pytest.approx(0.3 * 0.2)
    assert t1 == pytest.approx(t0 + d0)  # the landing starts where the primary ends
    assert d1 == pytest.approx(0.3)
    assert 1.875 * x1 / d1 < 0.5 * 1.875 * x0 / d0  # and is slow beside it
    assert op.eye.decide_at == pytest.approx(t1 + d1 + person.visual_delay)  # then the eyes judge


def test_a_hurried_reach_scatters_more(protocol):
    from dataclasses import replace
    from dyrac.experiment.participants.synthetic import endpoint_sd

    base = Participant.draw(1, 1)
    assert endpoint_sd(base, 0.3, 0.225) == pytest.approx(2.0 * endpoint_sd(base, 0.3, 0.45))
    spread = {}
    for reach in (0.25, 0.5):
        person = replace(base, reach_time=reach, reach_jitter=0.0)
        spread[reach] = np.std([_planned_reach(person, protocol, trial=k)[0][0][2] for k in range(300)])
    assert 1.6 < spread[0.25] / spread[0.5] < 2.4  # twice the speed, twice the scatter


@pytest.mark.slow
def test_study_resumes_after_an_interruption_with_the_same_results(tmp_path, protocol):
    cfg = load_config()
    opts = StudyOptions(participants=(1,), seed=3, phases=("task_switch",), trials_per_block=2)
    first = tmp_path / "a"
    s1 = run_simulated_study(first, cfg, protocol, opts, progress=False)
    assert s1.blocks_run == 20 and s1.trials == 40
    # an interruption: the last block's line never got written, its trials half
    lines = (first / "blocks.csv").read_text().splitlines()
    (first / "blocks.csv").write_text("\n".join(lines[:-1]) + "\n1,1,task_sw")
    trials = (first / "trials.csv").read_text().splitlines()
    full = list(trials)
    (first / "trials.csv").write_text("\n".join(trials[:-1]) + "\n")
    s2 = run_simulated_study(first, cfg, protocol, opts, progress=False)
    assert s2.blocks_run == 1 and s2.blocks_skipped == 19
    assert (first / "trials.csv").read_text().splitlines() == full
    s3 = run_simulated_study(first, cfg, protocol, opts, progress=False)
    assert s3.blocks_run == 0 and s3.blocks_skipped == 20
    rows = read_trials(first / "trials.csv")
    assert len(rows) == 40 and {r["condition"] for r in rows} == {"PA", "DA"}
    # another seed in the same folder is refused
    from dyrac.experiment.domain.store import StudyMismatch

    with pytest.raises(StudyMismatch, match="another seed"):
        run_simulated_study(first, cfg, protocol, StudyOptions(participants=(1,), seed=4,
                                                               phases=("task_switch",),
                                                               trials_per_block=2), progress=False)


@pytest.mark.slow
def test_trials_csv_and_traces(tmp_path, protocol):
    cfg = load_config()
    out = tmp_path / "s"
    run_simulated_study(out, cfg, protocol, StudyOptions(participants=(2,), seed=1,
                                                         phases=("reference",), trials_per_block=2),
                        progress=False)
    with (out / "trials.csv").open() as f:
        r = csv.DictReader(f)
        assert tuple(r.fieldnames) == TRIAL_COLUMNS
        rows = list(r)
    assert len(rows) == 12
    pr = [x for x in rows if x["condition"] == "PR"]
    dr = [x for x in rows if x["condition"] == "DR"]
    assert pr[1]["counted"] == "1" and pr[1]["travel_time"] != "" and pr[1]["max_output_velocity"] == ""
    assert dr[0]["max_output_velocity"] != "" and dr[0]["travel_time"] == ""
    block = load_trace(out / "traces" / "P02" / "reference_b4_DR.npz")
    tr = trial_trace(block, 1)
    assert tr["t"][0] == pytest.approx(0.0) and tr["tool_pos"].max() >= float(block["target"][0])
    # the velocities around every impact, as dyrac analyze plots them
    from dyrac.experiment.analysis.report import impact_plots, impact_traces

    rows_n = read_trials(out / "trials.csv")
    hits = [r for r in rows_n if r["condition"] == "DR" and r["impacted"]]
    around = impact_traces(rows_n, out / "traces", "reference", "DR")
    assert len(around) == len(hits) >= 1
    for r, tr in zip(hits, around):
        assert tr["t"][0] < -0.2 and 0.0 <= tr["t"][-1] <= 0.031
        before = tr["tool_vel"][tr["t"] < 0.0]
        assert before.max() == pytest.approx(r["max_output_velocity"], rel=1e-3)
    pngs = impact_plots(rows_n, out / "traces", tmp_path)
    assert [p.name for p in pngs] == ["impact_high.png", "impact_low.png", "impact_adaptive.png"]
    meta = json.loads((out / "study.json").read_text())
    assert meta["seed"] == 1 and meta["phases"] == ["reference"] and meta["source"] == "sim"
    assert (out / "participants.csv").read_text().startswith("number,")


@pytest.mark.slow
def test_parallel_study_writes_the_same_files(tmp_path, protocol):
    cfg = load_config()
    opts = dict(participants=(1, 2), seed=2, phases=("reference",), trials_per_block=1, traces=False)
    run_simulated_study(tmp_path / "one", cfg, protocol, StudyOptions(**opts, jobs=1), progress=False)
    run_simulated_study(tmp_path / "two", cfg, protocol, StudyOptions(**opts, jobs=2), progress=False)
    assert (tmp_path / "one" / "trials.csv").read_text() == (tmp_path / "two" / "trials.csv").read_text()


@pytest.mark.slow
def test_b1_and_b2_come_out_of_a_simulated_study(tmp_path, protocol):
    """The study's 24 synthetic participants, training and reference phases, every trial (the
    reference phase's results are the whole study's): B1 and B2 at p < 0.05, from the simulation.
    Untrained participants would not show B2: their strikes come before the soft tool's
    resonance helps (the first sweep, docs/experiment/sweeps.md); those who practised find it. A shortened
    protocol does not do: with the first 6 or 10 trials of every block (3 or 5 counted
    precision trials, and less training) B1 is not significant for 12 participants (p = 0.18,
    0.79): too few trials for travel times that are either a reach landing in the band at once
    or a corrected one."""
    from dyrac.experiment.analysis.report import analyze

    cfg = load_config()
    opts = StudyOptions(participants=tuple(range(1, 25)), seed=1, phases=("training", "reference"),
                        traces=False, jobs=2)
    run_simulated_study(tmp_path, cfg, protocol, opts, progress=False)
    a = analyze(read_trials(tmp_path / "trials.csv"))
    b1 = a.pair("travel_time", "median", "Low", "High")
    b2 = a.pair("max_output_velocity", "median", "Low", "High")
    assert b1.n == 24 and b2.n == 24
    assert b1.p < 0.05 and b1.median_diff > 0 and b1.verdict == "supported"  # L slower than H
    assert b2.p < 0.05 and b2.median_diff > 0 and b2.verdict == "supported"  # L faster than H
    assert a.pair("itae", "median", "Low", "High").verdict == "supported"
    # the adaptive mode is as good as H for precision here (H1.1)
    assert a.pair("travel_time", "median", "Adaptive", "High").verdict == "supported"


# -- the bench path: the same blocks over a real python-can bus, a person replaced ----------
def serve(cfg, operator, stop):
    _, th, errors = serve_nodes(cfg, stop, operator)
    return th, errors


@pytest.mark.slow
def test_lab_session_prompts_before_blocks_resumes_and_skips(tmp_path, protocol):
    """A session on python-can's virtual bus, simulated nodes in threads, the loop in lockstep
    and a synthetic participant in place of the person; Ctrl-C mid-block, then a new session."""
    import os
    import signal

    cfg = load_config(overrides={"bus.interface": "virtual", "bus.channel": channel("exp")})
    person = Participant.draw(1, 1)
    op = SyntheticOperator(person, "precision", cfg["handle"]["inertia"], 0.001,
                           lambda k: trial_rng(1, 1, 2, 1, k))
    stop = threading.Event()
    th, errors = serve(cfg, op.operator, stop)
    prompts: list[str] = []
    answers: list[str] = []

    def prompt(text):
        prompts.append(text)
        return answers.pop(0)

    def ctrl_c_in_block_2(ev):  # the operator presses Ctrl-C after the first trial of block 2
        if ev.kind == "result" and ev.block.block == 2 and ev.trial == 1:
            os.kill(os.getpid(), signal.SIGINT)

    opts = StudyOptions(participants=(1,), phases=("reference",), trials_per_block=2)
    try:
        answers[:] = ["", ""]
        s = run_lab_session(tmp_path, cfg, protocol, 1, opts, prompt=prompt,
                              listeners=[op.on_event, ctrl_c_in_block_2], observers=[op.observe],
                              realtime=False, console=open(os.devnull, "w"))
        assert s.interrupted and s.blocks_run == 1 and s.trials == 3
        assert len(prompts) == 2 and "reference block 1: PR" in prompts[0]
        assert "press Enter when ready" in prompts[0] and "reference block 2: PC" in prompts[1]
        rows = read_trials(tmp_path / "trials.csv")
        assert [(r["condition"], r["trial"]) for r in rows] == [("PR", 1), ("PR", 2), ("PC", 1)]
        assert rows[1]["dead_time"] is not None
        # a new session (a new process: the devices are started afresh too, see dyrac.harness.rig.BusRig):
        # block 1 is done, block 2 goes on from its pair's first trial (not written twice),
        # block 3 is skipped ("s"), then quit
        stop.set()
        th.join(5)
        stop = threading.Event()
        th, more = serve(cfg, op.operator, stop)
        errors += more
        answers[:] = ["", "s", "q"]
        prompts.clear()
        s2 = run_lab_session(tmp_path, cfg, protocol, 1, opts, prompt=prompt,
                               listeners=[op.on_event], observers=[op.observe], realtime=False,
                               console=open(os.devnull, "w"))
        assert s2.quit and s2.blocks_skipped == 1 and s2.blocks_run == 1 and s2.trials == 1
        assert "block 2: PC (2 trials)" in prompts[0] and "block 3: PA" in prompts[1]
        rows = read_trials(tmp_path / "trials.csv")
        assert [(r["condition"], r["trial"]) for r in rows] == [("PR", 1), ("PR", 2), ("PC", 1), ("PC", 2)]
        meta = json.loads((tmp_path / "study.json").read_text())
        assert meta["source"] == "bench"
    finally:
        stop.set()
        th.join(5)
    assert not errors


@pytest.mark.slow
def test_a_halt_at_the_bench_ends_the_session_with_its_reason_and_the_block_resumes(tmp_path):
    """A precision target beyond the envelope's position limit: the loop halts mid-block; the session
    says so and ends (no traceback), the trials before it stay, and the next session goes on."""
    import os

    path = tmp_path / "beyond.toml"
    # trial 1 reaches for 0.1, trial 3 for 2.9 rad (beyond the 2.8 rad position limit)
    path.write_text("[reference]\ntargets = [0.1, 0.4, 2.9, 2.6" + ", 0.1, 0.4" * 8 + "]\n")
    protocol = load_study_protocol(path)
    cfg = load_config(overrides={"bus.interface": "virtual", "bus.channel": channel("halt")})
    person = Participant.draw(1, 1)
    op = SyntheticOperator(person, "precision", cfg["handle"]["inertia"], 0.001,
                           lambda k: trial_rng(1, 1, 2, 1, k))
    opts = StudyOptions(participants=(1,), phases=("reference",), trials_per_block=4)
    out = tmp_path / "study"
    stop = threading.Event()
    th, errors = serve(cfg, op.operator, stop)
    try:
        s = run_lab_session(out, cfg, protocol, 1, opts, prompt=lambda text: "",
                            listeners=[op.on_event], observers=[op.observe], realtime=False,
                            console=open(os.devnull, "w"))
    finally:
        stop.set()
        th.join(5)
    assert not errors
    assert s.halted is not None and s.halted[0] == "P01 reference_b1_PR"
    assert s.halted[1].startswith("motion beyond the safety envelope: handle position +2.80")
    assert s.blocks_run == 0 and not s.interrupted
    rows = read_trials(out / "trials.csv")
    assert [(r["condition"], r["trial"]) for r in rows] == [("PR", 1), ("PR", 2)]  # the pair before it
    assert (out / "blocks.csv").read_text().count("\n") == 1  # the block is not done: it resumes
    # the next session offers the block again, from the halted trial's pair
    prompts: list[str] = []
    stop = threading.Event()
    th, more = serve(cfg, op.operator, stop)
    try:
        s2 = run_lab_session(out, cfg, protocol, 1, opts, prompt=lambda text: prompts.append(text) or "q",
                             realtime=False, console=open(os.devnull, "w"))
    finally:
        stop.set()
        th.join(5)
    assert not more and s2.quit and s2.halted is None
    assert "reference block 1: PR (4 trials, from trial 3)" in prompts[0]


@pytest.mark.slow
def test_dyrac_experiment_bench_reports_a_halt_in_one_line_and_exits_1(tmp_path, monkeypatch, capsys):
    """The command, in this process (the virtual bus reaches only its own process) against nodes in
    threads whose scripted hand goes to 3 rad, beyond the envelope's 2.8 rad: the first block halts."""
    import io

    from dyrac.cli.main import main

    conf = tmp_path / "bench.toml"
    conf.write_text(f'[bus]\ninterface = "virtual"\nchannel = "{channel("halt")}"\n'
                    '[operator]\nprofile = "step"\n[operator.step]\namplitude = 3.0\nrise_time = 0.3\n')
    cfg = load_config(conf)
    stop = threading.Event()
    _, th, errors = serve_nodes(cfg, stop)
    monkeypatch.setattr(sys, "stdin", io.StringIO("\n" * 4))
    try:
        code = main(["experiment", "--bench", "--participant", "1", "--out", str(tmp_path / "s"),
                     "--config", str(conf), "--phases", "reference", "--trials-per-block", "2",
                     "--json"])
    finally:
        stop.set()
        th.join(5)
    out, err = capsys.readouterr()
    assert code == 1, err
    s = json.loads(out[out.index("{"):])
    assert s["halted"]["block"] == "P01 reference_b1_PR" and s["stop_reason"] == s["halted"]["reason"]
    # the hand beyond the envelope halts the block; on a loaded machine the real-time loop may halt
    # it sooner (its nodes share this process: late answers, a node's SYNC supervision): any halt
    # is the point here; which one the motion gives is tested in lockstep above
    assert s["halted"]["reason"]
    assert f"dyrac experiment: P01 reference_b1_PR halted: {s['halted']['reason']}; the trials" in err
    assert "Traceback" not in err and not errors


# -- the command line ------------------------------------------------------------------------
def dyrac(*args, timeout=300):
    return subprocess.run(DYRAC + list(args), capture_output=True, text=True, timeout=timeout)


@pytest.mark.parametrize("args,needle", [
    (["--phases", "warmup"], "--phases: unknown phase 'warmup'"),
    (["--trials-per-block", "0"], "--trials-per-block must be trials per block, from 1 to 1000, got 0"),
    (["--participants", "0"], "--participants must be a number of participants, from 1 to 10000, got 0"),
    (["--participant", "3"], "--participant and the bus options (-i, -c, ...) go with --bench"),
    (["--bench"], "--bench needs --participant P"),
    (["--bench", "--participant", "1"], "no CAN interface: give -i/--interface"),
    (["--jobs", "2", "--viewer"], "the Rerun options need --jobs 1"),
])
@pytest.mark.slow
def test_experiment_cli_errors_are_one_line(args, needle, tmp_path, no_can_config_files):
    out = dyrac("experiment", "--out", str(tmp_path / "x"), *args)
    assert out.returncode == 2, out.stderr
    assert out.stderr.strip() == f"dyrac experiment: error: {needle}" or \
        out.stderr.strip().startswith(f"dyrac experiment: error: {needle}")
    assert len(out.stderr.strip().splitlines()) == 1


@pytest.mark.slow
def test_experiment_cli_runs_and_resumes(tmp_path):
    out = tmp_path / "study"
    args = ["experiment", "--out", str(out), "--participants", "1", "--phases", "IV",
            "--trials-per-block", "1", "--no-traces", "--json"]
    r = dyrac(*args)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    assert s["blocks_run"] == 20 and s["trials"] == 20 and s["phases"] == ["task_switch"]
    assert "20/20 blocks" in r.stderr  # the progress line
    r2 = dyrac(*args)
    assert json.loads(r2.stdout)["blocks_skipped"] == 20
    r3 = dyrac("experiment", "--out", str(out), "--participants", "1", "--phases", "IV",
               "--trials-per-block", "2", "--quiet")
    assert r3.returncode == 2 and "another trials_per_block" in r3.stderr


@pytest.mark.slow
def test_experiment_cli_interrupted_then_resumed_gives_the_same_trials(tmp_path):
    import signal
    import time

    # three participants on two processes: the third is still running when the first ends
    args = ["experiment", "--participants", "3", "--phases", "reference", "--trials-per-block",
            "2", "--quiet", "--no-traces"]
    out = tmp_path / "cut"
    # interrupted on the bus path (seconds per block: the signal lands mid-study; the compiled
    # batch would end it in a fraction of a second), resumed on the batch (the same trials)
    proc = subprocess.Popen(DYRAC + args + ["--out", str(out), "--jobs", "2", "--bus"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    blocks = out / "blocks.csv"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if blocks.exists() and len(blocks.read_text().splitlines()) >= 3:
            break
        time.sleep(0.02)
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=60)
    if proc.returncode == 0:
        pytest.skip("the study finished before the interruption landed")
    assert proc.returncode == 143 and "interrupted (SIGTERM)" in err
    done = len(blocks.read_text().splitlines()) - 1
    assert 2 <= done < 18
    again = dyrac(*args, "--out", str(out), "--json")
    assert again.returncode == 0, again.stderr
    assert json.loads(again.stdout)["blocks_skipped"] == done
    whole = dyrac(*args, "--out", str(tmp_path / "whole"))
    assert whole.returncode == 0, whole.stderr
    assert (out / "trials.csv").read_text() == (tmp_path / "whole" / "trials.csv").read_text()


@pytest.mark.slow
def test_each_trial_is_shown_in_the_rerun_task_view(tmp_path):
    from dyrac.telemetry.readback import Recording

    rdir = tmp_path / "rrd"
    r = dyrac("experiment", "--out", str(tmp_path / "s"), "--participants", "1", "--phases",
              "reference", "--trials-per-block", "2", "--rrd", str(rdir), "--quiet", "--no-traces")
    assert r.returncode == 0, r.stderr
    assert len(list(rdir.glob("P01_reference_b*.rrd"))) == 6
    rec = Recording(rdir / "P01_reference_b4_DR.rrd")
    t, results = rec.texts("task/result", "TextDocument:text")
    shown = [x for x in results if x]
    assert len(shown) == 2 and all("output velocity" in x and "rad/s" in x for x in shown)
    _, lines = rec.texts("task/instruction", "TextDocument:text")
    assert "Hit the target!" in lines and "Go to the start position" in lines
    assert rec.rows("task/target/box") >= 2 and rec.rows("task/cursor") > 0
    pr = Recording(rdir / "P01_reference_b1_PR.rrd")
    _, results = pr.texts("task/result", "TextDocument:text")
    assert any("travel time" in x or "not settled" in x for x in results if x)
    assert pr.rows("task/target/ring") >= 2


def test_block_prompt_names_the_block_and_where_it_resumes(protocol):
    from dyrac.experiment.runs.lab_session import block_prompt

    spec = protocol.blocks(1, ("reference",))[4]
    text = block_prompt(spec, 7)
    assert text.startswith("reference block 5: DC (20 trials, from trial 7).")
    assert "press Enter when ready (s: skip the block, q: quit)" in text


def test_phase_names():
    from dyrac.cli.experiment import parse_phases

    assert parse_phases("all") == PHASES
    assert parse_phases("reference, I") == ("familiarization", "reference")
    assert parse_phases("III,IV") == ("reference", "task_switch")
