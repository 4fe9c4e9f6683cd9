"""act-reason's use of execution time: contact-aware t_exec, information per second, and
t_eval / t_prep estimates a warm-up outlier cannot inflate."""

from __future__ import annotations

import numpy as np
import pytest

from actsense.engine.build.loader import load_task
from actsense.primitives.belief import ParticleBelief
from actsense.primitives.selection import ActReasonMemory
from test_act_reason import belief, make

from conftest import TASKS


def test_durations_match_the_looped_duration(rng):
    task, _ = load_task(TASKS / "table3" / "v_block_act_reason.yaml")
    sub = task.subtasks["S"]
    b = ParticleBelief.uniform(sub.space, 200, rng)
    for m in sub.actions.candidates(b, rng, 10):
        t = rng.uniform(0.0, m.lengths.sum() * 1.1, 25)
        ref = [m.duration(task.probe, float(x)) for x in t]
        assert m.durations(task.probe, t) == pytest.approx(ref, rel=1e-12, abs=1e-12)


def test_a_touch_that_stops_where_it_is_aimed_is_expected_shorter(rng):
    task, _ = load_task(TASKS / "table3" / "v_block_act_reason.yaml")
    sub = task.subtasks["S"]
    b = ParticleBelief.uniform(sub.space, 200, rng)
    pos = np.array([0.5, 0.0, 0.3])
    for m in sub.actions.candidates(b, rng, 10):
        full = sub.actions.t_exec(m, pos)
        at = m.aim["contact_at"]
        hit = sub.actions.t_exec_expected(m, pos, np.array([at]))
        # stopping after contact_at m instead of the whole path: the rest of the touch and its
        # way back are saved (the touch segment at touch speed, the way back at transit speed)
        saved = (m.lengths.sum() - at) * (1 / task.probe.touch_speed + 1 / task.probe.transit_speed)
        assert full - hit == pytest.approx(saved, rel=1e-9)
        assert sub.actions.t_exec_expected(m, pos, p_contact=0.5) == pytest.approx(0.5 * (full + hit))
        assert sub.actions.t_exec_expected(m, pos, np.array([at, 1e9]), np.array([3, 1])) == pytest.approx(
            0.75 * hit + 0.25 * full
        )


def test_rate_objective_prefers_the_short_touch_that_tells_nearly_as_much(rng):
    table = {"long": (4.0, 1.0), "short": (1.0, 0.6)}
    for objective, winner in (("rate", "short"), ("gain", "long")):
        clock, space, gain, sel = make(table, 20.0, objective=objective, candidates_max=6)
        s = sel.select(belief(rng), space, clock, rng)
        assert s.action.label == winner and s.info["objective"] == objective


def test_a_warm_up_outlier_does_not_inflate_t_ent():
    mem = ActReasonMemory(0.05, 0.05, n_full=50)
    mem.eval_times += [6.3] + [0.2] * 9  # the first evaluation compiled something
    mem.prep_times += [2.0, 0.1, 0.1]
    assert mem.t_eval == pytest.approx(0.2) and mem.t_prep == pytest.approx(0.1)
    assert mem.t_ent == pytest.approx(mem.t_rand + 0.1 + 50 * 0.2)
