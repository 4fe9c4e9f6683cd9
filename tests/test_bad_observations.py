"""Bad observations at run time: refused with a reason, the belief never corrupted, the run goes on.

A misbehaving backend (the real simulator, with some observations corrupted) returns NaN, a
zero-length normal, a contact point far from anything the space allows, a stop off the move.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from actsense.engine.backends.sim import SimBackend
from actsense.engine.build.loader import load_task
from actsense.engine.runlog.jsonl import read_records
from actsense.engine.run.compose import make_run
from actsense.primitives.actions import GuardedMove, Observation
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.context import Evidence, NullClock, RunContext
from actsense.primitives.observation_checks import check_observation
from actsense.primitives.spaces import ConfigurationSpace

ROOT = Path(__file__).resolve().parent.parent
TASK = ROOT / "tasks" / "table2" / "v_block.yaml"

NAN = float("nan")


def _move() -> GuardedMove:
    w = np.array([[0.5, 0.0, 0.1], [0.5, 0.0, 0.0]])
    return GuardedMove(w, np.array([0.05]), label="down")


def _space() -> ConfigurationSpace:
    return ConfigurationSpace("C", ("x", "y", "yaw"), np.array([0.4, -0.1, -1.0]), np.array([0.6, 0.1, 1.0]))


def _good() -> Observation:
    return Observation(
        True, np.array([0.5, 0.0, 0.06]), np.array([0.5, 0.0, 0.055]), np.array([0.0, 0.0, 1.0]), 0.04, 1.0
    )


def _check(obs, reach=0.05):
    return check_observation(_move(), obs, _space(), reach, 0.005, 0.005)


BAD = {
    "nan point": (dict(point=np.array([NAN, 0.0, 0.055])), "contact point"),
    "inf stop": (dict(stop=np.array([0.5, np.inf, 0.06])), "stop position"),
    "nan travelled": (dict(travelled=NAN), "travelled is nan"),
    "nan exec_time": (dict(exec_time=NAN), "exec_time is nan"),
    "negative exec_time": (dict(exec_time=-1.0), "exec_time is negative"),
    "zero normal": (dict(normal=np.zeros(3)), "zero length"),
    "no normal": (dict(normal=None), "no contact normal"),
    "bad shape": (dict(point=np.zeros(2)), "shape"),
    "point far from probe": (dict(point=np.array([0.5, 0.0, 0.01])), "from the probe centre"),
    "stop off the move": (dict(stop=np.array([0.55, 0.0, 0.06])), "off the move"),
    "stop past the end": (dict(travelled=0.3), "along a move"),
    "travelled disagrees": (dict(travelled=0.01), "from the reported stop"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_each_bad_observation_is_refused_with_its_reason(case):
    change, words = BAD[case]
    res = _check(dataclasses.replace(_good(), **change))
    assert res.refused and words in res.refused and res.refused.startswith("observation refused: ")


def test_a_point_no_pose_in_the_space_explains_is_refused():
    # the probe meets something at (0.5, 0, 0.06) but the object (reach 5 mm) can only be
    # around x in [0.4, 0.6], y in [-0.1, 0.1], z = 0: out of reach by 55 mm - 5 mm - 25 mm noise
    res = _check(_good(), reach=0.005)
    assert res.refused and "beyond the object's reach" in res.refused
    assert _check(_good(), reach=0.05).refused is None


def test_good_observation_kept_and_normal_made_unit():
    res = _check(_good())
    assert res.refused is None and res.observation is _good() or res.observation.normal.tolist() == [0, 0, 1]
    res = _check(dataclasses.replace(_good(), normal=np.array([0.0, 0.0, 3.0])))
    assert res.refused is None and np.allclose(res.observation.normal, [0, 0, 1]) and "rescaled" in res.notes[0]
    miss = Observation(False, _move().waypoints[-1].copy(), None, None, 0.1, 2.0)
    assert _check(miss).refused is None


@pytest.fixture(scope="module")
def task():
    t, _ = load_task(TASK, ["subtasks.S.particles=3000"])
    return t


def test_every_simulated_observation_is_accepted(task):
    """No false refusals: 40 real simulated touches all pass the checks."""
    sub = task.subtasks["S"]
    rng = np.random.default_rng(3)
    pose = np.array([0.53, -0.04, 0.0, 0.0, 0.0, 0.1])
    sim = SimBackend(task.object_model, pose, task.probe, task.workspace, rng)
    belief = ParticleBelief.uniform(sub.space, 500, rng)
    ctx = RunContext(NullClock())
    pf = sub.inference
    n_contacts = 0
    for _ in range(40):
        sel = sub.selector.select(
            belief, sub.actions, ctx, rng, sub.selector.start_run() if hasattr(sub.selector, "start_run") else None
        )
        obs = sim.execute(sel.action)
        n_contacts += obs.contact
        assert pf.check(belief, sel.action, obs).refused is None, obs
    assert n_contacts >= 20


def _filter_belief(task, rng):
    sub = task.subtasks["S"]
    return sub.inference, ParticleBelief.uniform(sub.space, 2000, rng)


def test_filter_refuses_and_keeps_the_belief(task):
    rng = np.random.default_rng(0)
    pf, belief = _filter_belief(task, rng)
    move = GuardedMove(np.array([[0.5, 0.0, 0.08], [0.5, 0.0, 0.0]]), np.array([0.05]), label="down")
    for obs in [
        Observation(True, np.array([0.5, 0.0, 0.03]), np.array([NAN, 0, 0.03]), np.array([0, 0, 1.0]), 0.05, 1.0),
        Observation(True, np.array([0.5, 0.0, 0.03]), np.array([0.5, 0.0, 0.025]), np.zeros(3), 0.05, 1.0),
        Observation(True, np.array([0.5, 0.0, 0.03]), np.array([0.5, 0.0, 0.025]), np.array([0, 0, 1.0]), NAN, 1.0),
    ]:
        ctx = RunContext(NullClock(), evidence=[Evidence(move, obs)])
        res = pf.update(belief, move, obs, ctx, rng)
        assert res.refused and res.belief is belief and not res.recovered
        w = res.belief.weights
        assert np.all(np.isfinite(w)) and abs(w.sum() - 1.0) < 1e-9


def test_recovery_skips_refused_evidence(task):
    """A refused observation left in ctx.evidence never reaches a recovery's reweighting."""
    rng = np.random.default_rng(1)
    pf, belief = _filter_belief(task, rng)
    pose = np.array([0.53, -0.04, 0.0, 0.0, 0.0, 0.1])
    sim = SimBackend(task.object_model, pose, task.probe, task.workspace, rng)
    down = GuardedMove(np.array([[0.53, -0.04, 0.08], [0.53, -0.04, 0.006]]), np.array([0.05]), label="down")
    bad = Observation(True, np.array([0.5, 0.0, 0.03]), np.array([NAN, 0.0, 0.03]), np.array([0, 0, 1.0]), 0.05, 1.0)
    good = sim.execute(down)
    assert good.contact
    ctx = RunContext(NullClock(), evidence=[Evidence(down, bad), Evidence(down, good)])
    total = pf.evidence_log_likelihood(belief, ctx.evidence)
    assert np.all(np.isfinite(total) | (total == -np.inf)) and np.isfinite(total).any()


class _Misbehaving(SimBackend):
    """The simulator, with every third observation corrupted in a rotating way."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.calls = 0

    def execute(self, move):
        obs = super().execute(move)
        self.calls += 1
        kind = self.calls % 12
        if kind == 1:
            return dataclasses.replace(
                obs, contact=True, point=np.array([NAN, NAN, NAN]), normal=np.array([0.0, 0.0, 1.0])
            )
        if kind == 4:
            return dataclasses.replace(obs, contact=True, normal=np.zeros(3), point=obs.stop - [0, 0, 0.005])
        if kind == 7:  # a contact point 2 m away from anything
            return dataclasses.replace(
                obs, contact=True, point=np.array([2.5, 2.0, 0.1]), normal=np.array([0.0, 0.0, 1.0])
            )
        if kind == 10:  # a stop beside the move
            return dataclasses.replace(obs, stop=obs.stop + [0.05, 0.0, 0.0])
        return obs


def test_misbehaving_backend_run_goes_on_with_a_sound_belief(task, tmp_path):
    def factory(task, true_pose, rng):
        return _Misbehaving(task.object_model, true_pose, task.probe, task.workspace, rng)

    checked = []

    def on_action(run, record):
        w = run.belief.weights
        assert np.all(np.isfinite(w)) and abs(float(w.sum()) - 1.0) < 1e-9
        assert np.all(np.isfinite(run.belief.particles))
        checked.append(record.belief.refused)

    log = tmp_path / "run.jsonl"
    run = make_run(task, 5, backend_factory=factory, log_path=log, on_action=on_action)
    result = run.run()
    run.log.close()
    refused = [r for r in checked if r]
    assert len(checked) >= 12 and len(refused) >= 4
    assert any("not finite" in r for r in refused) and any("zero length" in r for r in refused)
    assert any("probe centre" in r for r in refused) and any("off the move" in r for r in refused)
    recs = read_records(log)
    logged = [r.belief.refused for r in recs if r.type == "action" and r.belief.refused]
    assert logged == refused
    assert np.isfinite(result.time["total_s"]) and result.final_state in ("localized", "failed")


class _AlwaysNaN(SimBackend):
    def execute(self, move):
        obs = super().execute(move)
        return dataclasses.replace(obs, exec_time=NAN, travelled=NAN, stop=obs.stop * NAN)


def test_a_broken_backend_stops_the_run_safely(task, tmp_path):
    def factory(task, true_pose, rng):
        return _AlwaysNaN(task.object_model, true_pose, task.probe, task.workspace, rng)

    log = tmp_path / "run.jsonl"
    run = make_run(task, 2, backend_factory=factory, log_path=log)
    before = run.belief
    result = run.run()
    run.log.close()
    assert result.final_state == "failed" and result.actions == 3
    assert "observations were refused" in result.reason and "looks broken" in result.reason
    assert run.belief is before  # never touched
    assert np.isfinite(result.time["total_s"]) and result.time["total_s"] > 0  # the clock kept its sense
    recs = read_records(log)
    assert [r.type for r in recs].count("executed") == 3 and recs[-1].type == "end"
