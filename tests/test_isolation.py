"""A run owns its state: the loaded task graph is never changed by running it.

Seeds run on one loaded task in two orders, in fresh processes, and through bench's
``run_trials`` must give identical trials: the same actions, observations and estimate. The
fig8 graph exercises every kind of per-run state: the sequential selector's cursor (S1), the
evidence carried across arcs (S1 -> S2, and back on four misses), the probe position and the
belief transfer. The run clock charges computation from counted work, so that a run is a
pure function of its seed whatever the machine's load: the default cost-model clock.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

TASK = Path(__file__).resolve().parent.parent / "tasks" / "fig8" / "v_block_decoupled.yaml"
OVERRIDES = ["subtasks.S2.particles=20000"]
SEEDS = [0, 1, 2]


def trial(task, seed: int) -> dict:
    """One run -> what must not depend on anything but the seed."""
    from actsense.engine.run.compose import make_run

    from actsense.engine.runlog.records import Move, ObservationRecord

    steps: list = []

    def on_action(run, rec):  # the move and observation just learnt from, as the log writes them
        ev = run.ctx.evidence[-1]
        steps.append([rec.subtask, Move.of(ev.move).model_dump(), ObservationRecord.of(ev.obs).model_dump()])

    run = make_run(task, seed, on_action=on_action)
    res = run.run()
    return {
        "steps": steps,
        "estimate": res.estimate,
        "final": res.final_state,
        "path": res.path,
        "time": res.time["total_s"],
    }


def trials_in_order(seeds: list[int]) -> dict[int, dict]:
    from actsense.engine.build.loader import load_task

    task, _ = load_task(TASK, OVERRIDES)
    return {seed: trial(task, seed) for seed in seeds}


def _json(d: dict) -> dict:
    return json.loads(json.dumps(d))


def _fresh(args: list[str]) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, __file__, *args], stdout=subprocess.PIPE, text=True)


def _result(p: subprocess.Popen) -> dict:
    out, _ = p.communicate(timeout=600)
    assert p.returncode == 0
    return json.loads(out)


@pytest.mark.slow
def test_seeds_in_two_orders_and_in_fresh_processes_agree_trial_by_trial():
    """Every side runs in a fresh process (never in pytest's, whose global state other tests
    may have changed): the seeds in two orders on one loaded task, and each seed alone."""
    orders = _fresh(["--orders", *map(str, SEEDS)])
    alone = {s: _fresh([str(s)]) for s in SEEDS}
    both = _result(orders)
    forward, backward = both["forward"], both["backward"]
    fresh = {s: _result(p)[str(s)] for s, p in alone.items()}
    assert len({json.dumps(forward[str(s)]["steps"]) for s in SEEDS}) == len(SEEDS)  # the seeds do differ
    for s in SEEDS:
        assert forward[str(s)] == backward[str(s)], f"seed {s}: the run depends on the runs before it"
        assert forward[str(s)] == fresh[s], f"seed {s}: a fresh process runs it differently"
    # the path went through S2 at least once (the evidence crossed an arc)
    assert any("S2" in forward[str(s)]["path"] for s in SEEDS)


def test_bench_and_single_runs_agree_trial_by_trial(tmp_path):
    from actsense.engine.build.loader import load_task
    from actsense.engine.experiments.results import run_from_row
    from actsense.engine.experiments.trials import Trial, run_trial
    from actsense.engine.runlog.jsonl import read_records

    for seed in SEEDS:
        r = run_from_row(
            run_trial(Trial(str(TASK.resolve()), seed, base_overrides=tuple(OVERRIDES), log_dir=str(tmp_path)))
        )
        task, _ = load_task(TASK, OVERRIDES)  # a freshly loaded task per single run
        single = trial(task, seed)
        logged = [
            [e.subtask, e.move.model_dump(), e.observation.model_dump()]
            for e in read_records(r["log"])
            if e.type == "executed"
        ]
        assert logged == _json({"s": single["steps"]})["s"], f"seed {seed}: the bench trial ran it differently"
        assert r["estimate"] == single["estimate"] and r["path"] == single["path"]
        assert r["time"]["total_s"] == single["time"]


if __name__ == "__main__":  # a fresh process: the trials of the seeds given, as JSON
    argv = sys.argv[1:]
    if argv and argv[0] == "--orders":  # both orders on one loaded task, in this one process
        seeds = [int(a) for a in argv[1:]]
        from actsense.engine.build.loader import load_task

        task, _ = load_task(TASK, OVERRIDES)
        fwd = {s: trial(task, s) for s in seeds}
        bwd = {s: trial(task, s) for s in seeds[::-1]}
        print(json.dumps({"forward": fwd, "backward": bwd}))
    else:
        print(json.dumps(trials_in_order([int(a) for a in argv])))


def test_a_backend_reports_where_the_probe_is_and_the_ground_truth():
    """A robot's backend says where its probe is and that there is no ground truth: make_run
    starts the run there, with no true pose; a simulator's run keeps the pose drawn for it."""
    import numpy as np
    from actsense.engine.backends.sim import SimBackend
    from actsense.engine.build.loader import load_task
    from actsense.engine.backends.sim import sim_backend
    from actsense.engine.run.compose import make_run

    task = load_task(str(TASK), OVERRIDES)[0]
    at = np.array([0.31, -0.12, 0.27])

    class Robot(SimBackend):
        start_position = at

        def reported_true_pose(self, drawn):
            return None

    def robot(task, pose, rng):
        b = sim_backend(task, pose, rng)
        b.__class__ = Robot
        return b

    run = make_run(task, 0, backend_factory=robot)
    assert run.true_pose is None and np.array_equal(run.ctx.position, at) and run.ctx.position is not at
    sim = make_run(task, 0)
    assert sim.true_pose is not None and np.array_equal(sim.ctx.position, task.workspace.home_position())
