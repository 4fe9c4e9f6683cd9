"""Clocks: nested computation is charged once; the run log's executed and particle records."""

from __future__ import annotations

import numpy as np
import pytest

from actsense.engine.run import clock as clock_mod
from actsense.engine.run.clock import SimClock, WallClock


class FakeTime:
    """Stands in for the time module: perf_counter moves only when told."""

    def __init__(self) -> None:
        self.t = 100.0

    def perf_counter(self) -> float:
        return self.t


@pytest.fixture
def fake_time(monkeypatch):
    ft = FakeTime()
    monkeypatch.setattr(clock_mod, "time", ft)
    return ft


@pytest.mark.parametrize("make", [lambda: SimClock(2.0), WallClock])
def test_nested_computing_is_charged_once(fake_time, make):
    clock = make()
    with clock.computing():
        fake_time.t += 1.0
        with clock.computing():  # an arc's belief transfer inside the arc check
            fake_time.t += 3.0
            with clock.computing():
                fake_time.t += 0.5
        fake_time.t += 1.5
    scale = getattr(clock, "compute_slowdown", 1.0)
    assert clock.compute_s == pytest.approx(6.0 * scale)
    # a second block after the nest is charged too, once
    with clock.computing():
        fake_time.t += 1.0
    assert clock.compute_s == pytest.approx(7.0 * scale)


def test_sim_clock_now_inside_nested_blocks(fake_time):
    clock = SimClock(1.0)
    clock.advance(10.0)
    with clock.computing():
        fake_time.t += 1.0
        with clock.computing():
            fake_time.t += 2.0
            assert clock.now() == pytest.approx(13.0)
        assert clock.now() == pytest.approx(13.0)
    assert clock.now() == pytest.approx(13.0) and clock.execution_s == 10.0


def test_run_log_executed_before_action_with_a_weighted_particle_sample(tmp_path):
    from actsense.engine.build.loader import load_task
    from actsense.engine.runlog.jsonl import read_records
    from actsense.engine.run.compose import make_run

    from conftest import TASKS

    task, _ = load_task(
        TASKS / "fig8" / "v_block_decoupled.yaml",
        ["subtasks.S2.particles=5000", "log.particles=50", "limits.max_actions=4"],
    )
    a = make_run(task, 3, compute_slowdown=0.0, log_path=tmp_path / "a.jsonl")
    a.run()
    a.log.close()
    recs = read_records(tmp_path / "a.jsonl")
    kinds = [r.type for r in recs if r.type in ("executed", "action")]
    assert kinds == ["executed", "action"] * (len(kinds) // 2) and kinds
    for r in recs:
        if r.type == "action":
            p = r.particles
            x, w = np.array(p.x), np.array(p.w)
            assert p.dofs == list(r.belief.estimate) and x.shape == (len(w), len(p.dofs))
            assert 1 <= len(w) <= 50 and np.all(w > 0) and w.sum() == pytest.approx(1.0, abs=1e-5)
    # sampling more or no particles for the log does not change the run
    for n in (0, 500):
        t2, _ = load_task(
            TASKS / "fig8" / "v_block_decoupled.yaml",
            ["subtasks.S2.particles=5000", f"log.particles={n}", "limits.max_actions=4"],
        )
        b = make_run(t2, 3, compute_slowdown=0.0, log_path=tmp_path / f"b{n}.jsonl")
        b.run()
        b.log.close()
        other = read_records(tmp_path / f"b{n}.jsonl")
        assert _strip(other) == _strip(recs)
        if n == 0:
            assert all(r.particles is None for r in other if r.type == "action")


def _strip(records) -> list[dict]:
    """Run-log records without what may differ with log settings (samples, timing, fingerprint)."""
    drop = ("particles", "timing", "log", "task_fingerprint")
    return [{k: v for k, v in r.model_dump(by_alias=True).items() if k not in drop} for r in records]


def test_recording_clock_cuts_blocks_at_charges(monkeypatch):
    """What `actsense benchmark clock` fits on: each primitive's work up to its charge is a
    segment of its own, the block's tail a unit of "block"; the segments add up to the block."""
    from actsense.engine.run.clock import RecordingClock

    t = [0.0]
    monkeypatch.setattr(clock_mod.time, "perf_counter", lambda: t[0])
    monkeypatch.setattr(clock_mod.time, "process_time", lambda: t[0])
    c = RecordingClock()
    with c.computing():
        t[0] += 0.030  # a preparation ...
        c.charge("density", 100.0)
        c.charge("call", 1.0)  # ... reporting two kinds at once: one segment
        for _ in range(3):
            t[0] += 0.005  # an evaluation
            c.charge("sweep_grid", 10.0)
        with c.computing():  # nested: part of the same block
            t[0] += 0.002
            c.charge("particles", 5.0)
        t[0] += 0.001  # bookkeeping after the last charge
    segs = [(round(w, 6), k) for w, _, k, _ in c.segments]
    assert segs == [
        (0.030, {"density": 100.0, "call": 1.0}),
        (0.005, {"sweep_grid": 10.0}),
        (0.005, {"sweep_grid": 10.0}),
        (0.005, {"sweep_grid": 10.0}),
        (0.002, {"particles": 5.0}),
        (0.001, {"block": 1.0}),
    ]
    ((wall, work),) = c.blocks
    assert wall == pytest.approx(sum(w for w, _, _, _ in c.segments)) == pytest.approx(0.048)
    assert work == {"density": 100.0, "call": 1.0, "sweep_grid": 30.0, "particles": 5.0, "block": 1.0}
    assert c.compute_s == pytest.approx(0.048)


def test_clock_fit_recovers_coefficients_and_can_hold_the_known_ones():
    """`actsense benchmark clock`'s fit on segments of known cost: all kinds free, then with one
    kind held (``--new-kinds-only``): the held one is kept as given, the new one refitted."""
    from actsense.engine.tools.benchmarks.clock import fit

    rng = np.random.default_rng(3)
    true = {"call": 1e-3, "sweep_grid": 3e-7, "pair_rows": 7e-8}
    segments = []
    for _ in range(200):
        work = {"call": 1.0, "sweep_grid": float(rng.integers(100, 20000))}
        if rng.random() < 0.5:
            work["pair_rows"] = float(rng.integers(1000, 100000))
        segments.append((sum(true[k] * v for k, v in work.items()), work))
    runs = [{"blocks": segments, "segments": segments}]
    free = fit(runs)
    assert free == pytest.approx(true, rel=1e-6)
    held = fit(runs, {"call": 2e-3, "sweep_grid": 3e-7})
    assert held["call"] == 2e-3 and held["sweep_grid"] == 3e-7
    # the held call is dearer than the truth: the new kind absorbs what is left, never below 0
    assert held["pair_rows"] >= 0.0
    exact = fit(runs, {"call": 1e-3, "sweep_grid": 3e-7})
    assert exact["pair_rows"] == pytest.approx(7e-8, rel=1e-6)
