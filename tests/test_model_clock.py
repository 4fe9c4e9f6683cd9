"""The cost-model clock: computation charged from counted work, so act-reason's anytime loop
gives the same run on any machine and under any load."""

from __future__ import annotations

import subprocess
import sys

import pytest

from actsense.engine.run.clock import COEFFICIENTS, ModelClock, make_clock

from conftest import TASKS


def test_model_clock_charges_counted_work_only():
    c = ModelClock(compute_slowdown=3.0, coefficients={"sweep_grid": 1e-6, "call": 0.01, "block": 0.002})
    with c.computing():  # an outermost block costs one unit of "block"
        with c.computing():  # nesting costs nothing more
            c.charge("sweep_grid", 1000)
        assert c.now() == pytest.approx(3 * (0.002 + 1e-3))  # time advances as work is charged, inside the block
        c.charge("call")
        c.charge("made_up_kind", 5)
    assert c.now() == pytest.approx(3 * (0.002 + 1e-3 + 0.01)) and c.compute_s == pytest.approx(c.now())
    assert c.unknown == {"made_up_kind"} and c.work["sweep_grid"] == 1000 and c.work["block"] == 1
    c.advance(2.0)
    assert c.execution_s == 2.0 and c.now() == pytest.approx(2.0 + 0.039)
    assert isinstance(make_clock(), ModelClock) and set(COEFFICIENTS) >= {"sweep_grid", "sweep_exact", "call"}


def _act_reason_trial():
    from actsense.engine.build.loader import load_task
    from actsense.engine.run.compose import make_run

    task, _ = load_task(
        TASKS / "table3" / "v_block_act_reason.yaml", ["subtasks.S.particles=3000", "limits.max_actions=3"]
    )
    steps = []
    run = make_run(
        task,
        11,
        on_action=lambda r, rec: steps.append(
            (
                r.ctx.evidence[-1].move.to_dict(),
                r.ctx.evidence[-1].obs.to_dict(),
                rec.selection.candidates_evaluated,
                rec.selection.info["t_alloc"],
                rec.timing.t,
            )
        ),
    )
    res = run.run()
    return steps, res.estimate, res.time


def test_act_reason_run_is_the_same_under_a_cpu_hog():
    quiet = _act_reason_trial()
    hogs = [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(3)]
    try:
        loaded = _act_reason_trial()
    finally:
        for h in hogs:
            h.kill()
            h.wait()
    assert quiet == loaded
    steps, _, time = quiet
    assert time["compute_s"] > 0 and any(s[2] > 1 for s in steps)  # it did reason, and it was charged
