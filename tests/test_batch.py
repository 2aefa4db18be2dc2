"""The batch simulator against the bus path: the same trials both ways, the same traces.

The bus path is :class:`dyrac.harness.rig.SimRig` (frames, E2E, nodes on the
in-process bus); the batch is :class:`dyrac.harness.batch.BatchBench` (all
trials at once, numpy) and, for the study's blocks, the compiled kernel
(:mod:`dyrac.experiment.simulation.kernel`). Both run the same physics, controller, law and
limit functions; the batch reproduces quantisation, the one-cycle command
delay, the start-up and the wall's timing. Laws computed with ``math.exp``
on the bus and ``numpy.exp`` in the batch may differ in the last bit of
the unquantised stiffness set point; everything carried by a frame is equal
bit for bit.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dyrac.experiment.simulation.batch import BlockJob, run_blocks
from dyrac.experiment.participants.synthetic import Participant
from dyrac.experiment.simulation.lockstep import run_block
from dyrac.experiment.domain.study_protocol import load_study_protocol
from dyrac.harness.batch import BatchBench, lane_for
from dyrac.harness.config import load_config
from dyrac.harness.parts import make_operator_from
from dyrac.harness.rig import SimRig
from dyrac.loop.listener import LoopListener
from dyrac.loop.trace import COLUMNS, Trace
from dyrac.sim_ecu.model import ActuatorBatch

from .golden.make_traces import case_config

SECONDS = 1.2
CASES = [("H", "strike"), ("L", "reach"), ("L", "strike"), ("A", "step"), ("A", "strike")]
#: set points the law computes (math.exp on the bus, numpy.exp in the batch)
UNQUANTISED = [COLUMNS.index(c) for c in ("k_set", "b_set")]


def _config(mode, operator, law="exponential"):
    cfg = case_config(mode, operator)
    cfg["impedance"]["law"] = law
    return cfg


def _bus(cfg):
    trace = Trace()
    with SimRig(cfg) as rig:
        rig.run(cfg, SECONDS, trace=trace)
    return trace.array()


def _assert_same(batch, bus):
    assert batch.shape == bus.shape
    exact = [i for i in range(len(COLUMNS)) if i not in UNQUANTISED]
    np.testing.assert_array_equal(batch[:, exact], bus[:, exact])
    np.testing.assert_allclose(batch[:, UNQUANTISED], bus[:, UNQUANTISED], rtol=0, atol=1e-9)


@pytest.fixture(scope="module")
def bus_traces():
    cases = CASES + [("A", "strike", "peak_hold")]
    return {c: _bus(_config(*c)) for c in cases}


@pytest.mark.parametrize("scalar_near", [0, 8])
@pytest.mark.slow
def test_batch_traces_equal_the_bus_path(bus_traces, scalar_near, monkeypatch):
    # lanes at the wall step as arrays (0) or one by one through the single model's function (8)
    monkeypatch.setattr(ActuatorBatch, "SCALAR_NEAR", scalar_near)
    cases = list(bus_traces)
    cfgs = [_config(*c) for c in cases]
    # one batch holds every case: lanes of different laws, operators and walls side by side
    lanes = [lane_for(cfg, make_operator_from(cfg), SECONDS, trace=Trace(), tag=c)
             for c, cfg in zip(cases, cfgs)]
    BatchBench(cfgs[0], len(lanes)).run(lanes)
    for lane in lanes:
        _assert_same(lane.trace.array(), bus_traces[lane.tag])


@pytest.mark.slow
def test_lanes_refill_and_width_does_not_matter(bus_traces):
    # three slots for six runs: slots are reused, results are the same
    cases = list(bus_traces)
    cfgs = [_config(*c) for c in cases]
    lanes = [lane_for(cfg, make_operator_from(cfg), SECONDS, trace=Trace(), tag=c)
             for c, cfg in zip(cases, cfgs)]
    results = BatchBench(cfgs[0], 3).run(lanes)
    assert len(results) == len(cases)
    for lane in lanes:
        _assert_same(lane.trace.array(), bus_traces[lane.tag])


@pytest.fixture(scope="module")
def block_jobs():
    """Precision and dynamic blocks of two participants (one A, one L/H first) and their
    bus-path outcomes."""
    cfg = load_config()
    protocol = load_study_protocol()
    jobs = []
    for p in (1, 8):
        person = Participant.draw(p, 3)
        for spec in protocol.blocks(p, ("reference",), trials_per_block=2)[2:4]:  # PA and DR/DA
            jobs.append(BlockJob(spec, person, 3, key=(p, spec.key)))
    bus = {job.key: run_block(cfg, protocol, job.spec, job.person, job.seed) for job in jobs}
    return cfg, protocol, jobs, bus


@pytest.mark.parametrize("engine", ["compiled", "numpy"])
@pytest.mark.slow
def test_batch_blocks_give_the_bus_path_trials(block_jobs, engine):
    """Synthetic participants, tasks and measures in the batch: the same trials as on the bus."""
    cfg, protocol, jobs, bus = block_jobs
    runs = run_blocks(cfg, protocol, jobs, width=len(jobs), engine=engine)
    assert sorted(r.job.key for r in runs) == sorted(bus)
    for r in runs:
        ref = bus[r.job.key]
        assert [dataclasses.asdict(x) for x in r.records] == [dataclasses.asdict(x) for x in ref.records]
        n = r.trace.rows
        # the bus path goes on with its halt cycles after the script ended
        _assert_same(r.trace.array(), ref.trace.array()[:n])


@pytest.mark.slow
def test_compiled_engine_buffers_grow_and_give_the_same_trials(block_jobs, monkeypatch):
    """Trace buffers of 100 rows (moved out 100 times a block), room for one sub-movement and a
    two-sample delay line at first (grown as the participants need more): nothing changes."""
    from dyrac.experiment.simulation import compiled as batch_compiled

    monkeypatch.setattr(batch_compiled, "CHUNK", 100)
    monkeypatch.setattr(batch_compiled, "SEGMENTS", 1)
    monkeypatch.setattr(batch_compiled, "DELAY", 2)
    cfg, protocol, jobs, bus = block_jobs
    runs = run_blocks(cfg, protocol, jobs, width=3, engine="compiled")
    assert sorted(r.job.key for r in runs) == sorted(bus)
    for r in runs:
        ref = bus[r.job.key]
        assert [dataclasses.asdict(x) for x in r.records] == [dataclasses.asdict(x) for x in ref.records]
        _assert_same(r.trace.array(), ref.trace.array()[:r.trace.rows])


@pytest.mark.slow
def test_compiled_and_numpy_engines_agree_on_every_task_and_learner():
    """Familiarization (free motion), training and the task switch, learners carried from block
    to block: the two batch engines give the same records and traces, bit for bit."""
    import copy

    from dyrac.experiment.simulation.batch import run_chains

    cfg = load_config()
    protocol = load_study_protocol()
    chains = []
    for p in (3, 12):
        person = Participant.draw(p, 7)
        free = [dataclasses.replace(s, duration=6.0) for s in protocol.blocks(p, ("familiarization",))[:1]]
        specs = free + protocol.blocks(p, ("training",), 2)[:2] + protocol.blocks(p, ("task_switch",), 2)[:2]
        learner = person.learner(7)
        chains.append([BlockJob(s, person, 7, key=(p, s.key), learner=learner) for s in specs])
    out = {}
    for engine in ("compiled", "numpy"):
        mine = [[dataclasses.replace(j, learner=copy.deepcopy(j.learner)) for j in c] for c in chains]
        for c in mine:  # one learner per chain, shared by its blocks
            for j in c[1:]:
                j.learner = c[0].learner
        out[engine] = {r.job.key: r for r in run_chains(cfg, protocol, mine, width=2, engine=engine)}
    assert sorted(out["compiled"]) == sorted(out["numpy"]) and len(out["compiled"]) == 10
    for key, r in out["compiled"].items():
        ref = out["numpy"][key]
        assert [dataclasses.asdict(x) for x in r.records] == [dataclasses.asdict(x) for x in ref.records]
        np.testing.assert_array_equal(r.trace.array(), ref.trace.array())


def test_unknown_batch_engine_is_refused():
    cfg = load_config()
    with pytest.raises(ValueError, match="unknown batch engine 'gpu'"):
        run_blocks(cfg, load_study_protocol(), [], engine="gpu")


@pytest.mark.parametrize("engine", ["compiled", "numpy"])
@pytest.mark.slow
def test_learning_participants_in_chains_give_the_bus_path_trials(engine):
    """A participant who learns from block to block: a chain of blocks in the batch, in order."""
    import copy

    from dyrac.experiment.simulation.batch import run_chains

    cfg = load_config()
    protocol = load_study_protocol()
    chains, bus = [], {}
    for p in (2, 9):
        person = Participant.draw(p, 5)
        # task-switch blocks repeat a condition: what was learnt in one block shapes the next
        # (with a fresh learner per block the third and fourth blocks come out otherwise)
        specs = protocol.blocks(p, ("task_switch",))[:4]
        learner = person.learner(5)
        chains.append([BlockJob(s, person, 5, key=(p, s.key), learner=copy.deepcopy(learner))
                       for s in specs[:1]])
        # the chain's later blocks share the first one's learner, as a study carries it
        for s in specs[1:]:
            chains[-1].append(BlockJob(s, person, 5, key=(p, s.key), learner=chains[-1][0].learner))
        for s in specs:
            bus[(p, s.key)] = run_block(cfg, protocol, s, person, 5, learner=learner)
    runs = run_chains(cfg, protocol, chains, width=2, engine=engine)
    assert sorted(r.job.key for r in runs) == sorted(bus)
    for r in runs:
        ref = bus[r.job.key]
        assert [dataclasses.asdict(x) for x in r.records] == [dataclasses.asdict(x) for x in ref.records]


@pytest.mark.slow
def test_dyrac_experiment_batch_and_bus_write_the_same_trials(tmp_path):
    import subprocess
    import sys

    out = {}
    for engine in ("batch", "bus"):
        d = tmp_path / engine
        argv = [sys.executable, "-m", "dyrac.cli.main", "experiment", "--out", str(d), "--participants", "1",
                "--phases", "reference", "--trials-per-block", "2", "--no-traces", "--quiet", "--json"]
        r = subprocess.run(argv + (["--bus"] if engine == "bus" else []), capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        assert f'"engine": "{engine}"' in r.stdout
        if engine == "batch":
            assert '"batch_engine": "compiled"' in r.stdout
        out[engine] = (d / "trials.csv").read_text()
    assert out["batch"] == out["bus"] and out["batch"].count("\n") == 1 + 6 * 2
    r = subprocess.run([sys.executable, "-m", "dyrac.cli.main", "experiment", "--batch-width", "0"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--batch-width" in r.stderr


@pytest.mark.slow
def test_the_kernel_drops_its_cache_when_a_file_it_compiles_in_changed(monkeypatch, tmp_path):
    """Numba checks a cached function against its own file only: the kernel's digest of every file
    it compiles in decides, and a mismatch flushes every cached function of the kernel."""
    from pathlib import Path

    from dyrac.experiment.simulation import kernel as K

    import numba

    stamp = Path(K.advance._cache._cache_path) / "batch_kernel.sources"
    flushed = []
    names = sorted(n for n, v in vars(K).items() if isinstance(v, numba.core.registry.CPUDispatcher))
    assert {"advance", "_script"} <= set(names)
    for name in names:
        fn = getattr(K, name)
        monkeypatch.setattr(fn._cache, "flush", lambda name=name: flushed.append(name))
    K._refresh_cache()  # the digest matches: nothing is flushed
    assert flushed == [] and stamp.exists()
    digest = stamp.read_text()
    stamp.write_text("a digest of other files")
    K._refresh_cache()
    assert sorted(flushed) == names
    assert stamp.read_text() == digest


@pytest.mark.slow
def test_sweep_style_lanes_of_different_laws_bandwidths_and_ranges_agree_across_engines():
    """Lanes of one batch with their own law (paper's, peak-hold), stiffness-motor bandwidth and
    k_min, as a sweep runs them: the compiled engine gives the numpy engine's trials and traces."""
    protocol = load_study_protocol()
    variants = [{}, {"impedance.law": "peak_hold", "impedance.hold_decay": 0.25},
                {"actuator.stiffness_cutoff_hz": 5.0, "impedance.k_min": 20.0},
                {"impedance.law": "peak_hold", "impedance.hold_decay": 0.6, "actuator.stiffness_cutoff_hz": 20.0}]
    cfgs = [load_config(None, v) for v in variants]
    jobs = []
    for i, c in enumerate(cfgs):
        for spec in protocol.blocks(4, ("reference",), 2):
            if spec.condition in ("PA", "DA"):
                jobs.append(BlockJob(spec, Participant.draw(4, 2), 2, key=(i, spec.key), cfg=c))
    out = {e: {r.job.key: r for r in run_blocks(cfgs[0], protocol, jobs, width=len(jobs), engine=e)}
           for e in ("compiled", "numpy")}
    assert len(out["compiled"]) == len(jobs) == 8
    vel = set()
    for key, r in out["compiled"].items():
        ref = out["numpy"][key]
        assert [dataclasses.asdict(x) for x in r.records] == [dataclasses.asdict(x) for x in ref.records]
        np.testing.assert_array_equal(r.trace.array(), ref.trace.array())
        vel.update(x.max_output_velocity for x in r.records if x.max_output_velocity is not None)
    assert len(vel) >= 6  # the variants do differ


@pytest.mark.slow
def test_an_overlapping_strike_reverses_without_a_stop_and_is_the_bus_paths_on_the_batch():
    """A negative pause: the forward sub-movement starts inside the backswing, the intent's
    velocity passes through zero without dwelling there; the compiled batch gives the bus path's
    trials and trace for it."""
    from dyrac.experiment.participants.synthetic import BOX, SyntheticOperator

    cfg, protocol = load_config(), load_study_protocol()
    person = dataclasses.replace(Participant.draw(2, 3), pause=-0.1, backswing_time=0.3)
    op = SyntheticOperator(person, "dynamic", 0.01, 0.001, lambda trial: np.random.default_rng(trial))
    op.eye.goal, op.eye.kind = 0.3, BOX
    op._strike(0.0)
    (t_back, d_back, _), (t_fwd, _, _) = op.segs[:op.eye.nseg]
    assert t_fwd < t_back + d_back  # the forward swing begins before the backswing ended
    ts = np.arange(0.0, t_fwd + 0.3, 0.001)
    v = np.array([op.reference(t)[1] for t in ts])
    moving = (ts > t_back + 0.02) & (ts < t_fwd + 0.1)
    assert (np.abs(v[moving]) > 1e-3).sum() >= moving.sum() - 3  # no dwell at zero speed
    jobs = [BlockJob(spec, person, 3, key=spec.key)
            for spec in protocol.blocks(2, ("reference",), trials_per_block=2) if spec.task == "dynamic"]
    bus = {job.key: run_block(cfg, protocol, job.spec, job.person, job.seed) for job in jobs}
    for r in run_blocks(cfg, protocol, jobs, width=len(jobs), engine="compiled"):
        ref = bus[r.job.key]
        assert [dataclasses.asdict(x) for x in r.records] == [dataclasses.asdict(x) for x in ref.records]
        _assert_same(r.trace.array(), ref.trace.array()[:r.trace.rows])


# -- motion supervision: the bus path's halt, cycle and reason, on every engine -----------------
class _Halts(LoopListener):
    """Keeps every halt the loop begins: (cycle, reason)."""

    def __init__(self):
        self.seen = []

    def on_halt(self, cycle, reason):
        self.seen.append((cycle, reason))


def _halted_bus_run(cfg, duration, mode):
    halts = _Halts()
    trace = Trace()
    with SimRig(cfg) as rig:
        result = rig.run(cfg, duration, mode=mode, trace=trace, listeners=[halts])
    assert len(halts.seen) == 1 and halts.seen[0][1] == result.stop_reason
    return halts.seen[0][0], result.stop_reason, trace.array()


#: scripted operators that leave the envelope's [motion] figures (as tests/test_safety.py drives
#: ``dyrac sim``): the handle beyond +-2.8 rad, beyond 60 rad/s, 2 rad ahead of a slow tool
MOTION_CASES = [
    ("[operator.step]\namplitude = 3.0\nrise_time = 0.3\n", "A", "(motion.position_limit)"),
    ("[operator.step]\namplitude = 2.0\nrise_time = 0.01\n", "L", "(motion.velocity_limit)"),
    ("[operator.step]\namplitude = 2.4\nrise_time = 0.2\n[limits]\njoint_slew_rate = 0.5\n", "H",
     "(motion.tracking_error)"),
]


@pytest.mark.parametrize("toml,mode,figure", MOTION_CASES)
def test_a_scripted_operator_beyond_the_envelope_halts_the_batch_at_the_bus_paths_cycle(
        tmp_path, toml, mode, figure):
    conf = tmp_path / "c.toml"
    conf.write_text(toml + '[operator]\nprofile = "step"\n')
    cfg = load_config(conf)
    k, reason, bus = _halted_bus_run(cfg, 3.0, mode)
    assert reason.startswith("motion beyond the safety envelope: ") and reason.endswith(figure)
    lane = lane_for(cfg, make_operator_from(cfg), 3.0, mode=mode, trace=Trace())
    (res,) = BatchBench(cfg, 1).run([lane])
    assert res.halted == reason and res.cycles == k + 1  # ends with the cycle the loop halted in
    # every row the same, the halting cycle's (its halt commands) included
    _assert_same(lane.trace.array(), bus[:k + 1])


#: a precision block whose first target lies beyond the position limit: the participant reaches
#: for 2.9 rad (counted pairs +-0.3 rad apart, as the protocol's check asks)
BEYOND = "[reference]\ntargets = [2.9, 2.6" + ", 0.1, 0.4" * 9 + "]\n"


@pytest.mark.slow
def test_a_block_beyond_the_envelope_halts_at_the_same_cycle_on_every_engine(tmp_path):
    path = tmp_path / "beyond.toml"
    path.write_text(BEYOND)
    cfg, protocol = load_config(), load_study_protocol(path)
    person = Participant.draw(1, 3)
    spec = next(s for s in protocol.blocks(1, ("reference",), trials_per_block=2) if s.condition == "PR")
    halts = _Halts()
    bus = run_block(cfg, protocol, spec, person, 3, telemetry=halts)
    assert bus.halted is not None and bus.halted.startswith(
        "motion beyond the safety envelope: handle position +2.80") and bus.records == []
    ((k, reason),) = halts.seen
    assert reason == bus.halted
    for engine in ("numpy", "compiled"):
        (run,) = run_blocks(cfg, protocol, [BlockJob(spec, person, 3)], width=1, engine=engine)
        assert (engine, run.halted) == (engine, bus.halted)
        assert run.trace.rows == k + 1 and run.records == []
        _assert_same(run.trace.array(), bus.trace.array()[:k + 1])


def _dyrac(*argv):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "dyrac.cli.main", *argv], capture_output=True, text=True)


@pytest.mark.slow
def test_a_study_records_a_halted_block_and_runs_no_later_block_of_its_participant(tmp_path):
    import csv
    import json

    path = tmp_path / "beyond.toml"
    path.write_text(BEYOND)
    got = {}
    for engine in ("batch", "bus"):
        d = tmp_path / engine
        argv = ["experiment", "--out", str(d), "--protocol", str(path), "--participants", "1",
                "--phases", "training,reference", "--trials-per-block", "2", "--quiet", "--json"]
        r = _dyrac(*argv, *(["--bus"] if engine == "bus" else []))
        assert r.returncode == 1, r.stderr  # halted, as a halted dyrac sim
        s = json.loads(r.stdout)
        ((halt,),) = [s["halted"]]
        assert halt["block"] == "P01 reference_b1_PR"
        assert halt["reason"].startswith("motion beyond the safety envelope: handle position +2.80")
        assert s["blocks_run"] == 7 and s["blocks_not_run"] == 5  # six training blocks, then the halt
        assert f"dyrac experiment: P01 reference_b1_PR halted: {halt['reason']}" in r.stderr
        with (d / "blocks.csv").open() as f:
            blocks = list(csv.DictReader(f))
        assert [b["halted"] for b in blocks] == [""] * 6 + [halt["reason"]]
        assert blocks[-1]["trials"] == "0"
        trials = (d / "trials.csv").read_text()
        assert "reference" not in trials and trials.count("\n") == 1 + 6 * 2  # no halted trial as data
        assert not (d / "traces" / "P01" / "reference_b1_PR.npz").exists()
        got[engine] = ([{k: v for k, v in b.items() if k not in ("wall_time_s", "sim_time_s")}
                        for b in blocks], trials, [float(b["sim_time_s"]) for b in blocks])
    assert got["batch"][:2] == got["bus"][:2]  # the same halt with the same reason on both paths
    # and in the same cycle: on the bus a block's run goes on HALT_CYCLES = 20 cycles in its halt
    # path, begun in the cycle after its script ended (in the halting cycle, for the halted block)
    after = [0.020] * 6 + [0.019]
    assert got["bus"][2] == pytest.approx([t + a for t, a in zip(got["batch"][2], after)], abs=1e-9)
    # resumed: nothing more runs, the halt is still told
    r = _dyrac("experiment", "--out", str(tmp_path / "batch"), "--protocol", str(path), "--participants", "1",
               "--phases", "training,reference", "--trials-per-block", "2", "--quiet", "--json")
    s = json.loads(r.stdout)
    assert r.returncode == 1 and s["blocks_run"] == 0 and s["blocks_skipped"] == 7
    assert [h["block"] for h in s["halted"]] == ["P01 reference_b1_PR"] and s["blocks_not_run"] == 5


@pytest.mark.slow
def test_a_sweep_marks_halted_units_and_keeps_them_out_of_its_medians(tmp_path):
    import csv
    import json

    path = tmp_path / "beyond.toml"
    path.write_text(BEYOND)
    d = tmp_path / "sweep"
    r = _dyrac("sweep", "--out", str(d), "--protocol", str(path), "--participants", "1", "--trials", "2",
               "--grid", "a=6", "--jobs", "1", "--quiet", "--json")
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    precision = [h for h in s["halted"] if h["task"] == "precision"]
    assert len(precision) == s["points"]  # every law's precision unit reaches for 2.9 rad
    assert all(h["reason"].startswith("motion beyond the safety envelope: ") for h in precision)
    assert f"participant 1, precision: halted: {precision[0]['reason']}" in r.stderr
    with (d / "units.csv").open() as f:
        units = list(csv.DictReader(f))
    for u in units:
        if u["halted"]:
            assert u["travel_time"] == u["itae"] == u["output_velocity"] == u["gain"] == ""
    with (d / "points.csv").open() as f:
        points = list(csv.DictReader(f))
    assert all(int(p["halted"]) >= 1 and p["travel_time_ms"] == "" and p["pareto"] == "0" for p in points)
    assert s["pareto"] == []


@pytest.mark.slow
def test_halted_blocks_are_recorded_the_same_with_worker_processes(tmp_path):
    """Two participants in two processes, on the batch and on the bus path: each halts in its
    first reference block, and both folders hold the same rows as one process writes."""
    import csv

    path = tmp_path / "beyond.toml"
    path.write_text(BEYOND)
    got = {}
    for engine, jobs in (("batch", "1"), ("batch", "2"), ("bus", "2")):
        d = tmp_path / f"{engine}{jobs}"
        r = _dyrac("experiment", "--out", str(d), "--protocol", str(path), "--participants", "2",
                   "--phases", "training,reference", "--trials-per-block", "2", "--no-traces", "--quiet",
                   "--jobs", jobs, *(["--bus"] if engine == "bus" else []))
        assert r.returncode == 1, r.stderr
        assert "2 blocks halted (blocks.csv: halted); their participants' 10 later blocks not run" in r.stderr
        with (d / "blocks.csv").open() as f:
            blocks = [{k: v for k, v in b.items() if k not in ("wall_time_s", "sim_time_s")}
                      for b in csv.DictReader(f)]
        assert [(b["participant"], b["phase"], b["block"]) for b in blocks if b["halted"]] == [
            ("1", "reference", "1"), ("2", "reference", "1")]
        got[engine, jobs] = (blocks, (d / "trials.csv").read_text())
    assert got["batch", "1"] == got["batch", "2"] == got["bus", "2"]


class _Seen(LoopListener):
    """The last cycle a run's rows reached (for a stop that turns true after a given row)."""

    def __init__(self):
        self.k = -1

    def on_cycle(self, row):
        self.k = int(row[1])


def test_the_cycle_after_a_stop_is_supervised_as_on_the_bus(tmp_path):
    """The loop supervises a cycle before it asks ``stop()``: a stop that a hook turned true in
    the cycle just before a breach still ends in the motion halt, on the bus and in the batch."""
    toml, mode, _ = MOTION_CASES[0]
    conf = tmp_path / "c.toml"
    conf.write_text(toml + '[operator]\nprofile = "step"\n')
    cfg = load_config(conf)
    k, reason, _ = _halted_bus_run(cfg, 3.0, mode)  # where the breach comes without a stop
    seen, halts = _Seen(), _Halts()
    with SimRig(cfg) as rig:  # a stop due after row k - 1, as a task that ended there asks
        result = rig.run(cfg, 3.0, mode=mode, listeners=[seen, halts], stop=lambda: seen.k >= k - 1)
    assert halts.seen == [(k, reason)] and result.stop_reason == reason
    mine = _Seen()
    lane = lane_for(cfg, make_operator_from(cfg), 3.0, mode=mode, on_cycle=mine.on_cycle,
                    stop=lambda: mine.k >= k - 1)
    (res,) = BatchBench(cfg, 1).run([lane])
    assert (res.stopped, res.cycles, res.halted) == (True, k, reason)  # ended with row k - 1, halted


@pytest.mark.slow
def test_the_progress_line_of_a_study_with_a_halt_ends_full(tmp_path):
    """The halted participant's later blocks leave the total: the last line is whole, not 7/12."""
    import io

    from dyrac.experiment.runs.study import StudyOptions, run_simulated_study

    path = tmp_path / "beyond.toml"
    path.write_text(BEYOND)
    line = io.StringIO()
    s = run_simulated_study(tmp_path / "s", load_config(), load_study_protocol(path),
                            StudyOptions(participants=(1,), phases=("training", "reference"),
                                         trials_per_block=2), progress=line)
    assert [h for h, _ in s.halted] == ["P01 reference_b1_PR"] and s.blocks_not_run == 5
    last = line.getvalue().splitlines()[-1]
    assert f"[{'#' * 24}] 7/7 blocks  P01 reference_b1_PR" in last, line.getvalue()
