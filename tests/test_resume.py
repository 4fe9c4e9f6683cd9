"""`--resume RUN.jsonl`: a run interrupted by a fault, then resumed, ends as if never interrupted."""

from __future__ import annotations

import json

import pytest

from actsense.engine.backends.base import ProbeBackend
from actsense.engine.cli.main import main
from actsense.engine.backends.base import BackendFault
from actsense.engine.build.loader import load_task
from actsense.engine.runlog.recording import read_recording
from actsense.engine.run.resume import ResumeError, load_for_resume
from actsense.engine.runlog.jsonl import read_records
from actsense.engine.backends.sim import sim_backend
from actsense.engine.run.compose import make_run
from conftest import TASKS

TASK = TASKS / "fig8" / "v_block_decoupled.yaml"
SETS = ["subtasks.S1.particles=2000", "subtasks.S2.particles=10000"]
SEED = 2
K = 4  # the link drops at action K + 1


def _task(sets=SETS):
    return load_task(TASK, sets)[0]


class DropsAt(ProbeBackend):
    """The simulator, whose link fails when asked for action ``k + 1``."""

    def __init__(self, inner, k: int) -> None:
        self.inner, self.k, self.n = inner, k, 0

    def execute(self, move):
        self.n += 1
        if self.n > self.k:
            raise BackendFault("connection to the robot lost (test)")
        return self.inner.execute(move)

    def home(self):
        return self.inner.home()

    def close(self):
        self.inner.close()

    def signals(self):
        return set()


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    d = tmp_path_factory.mktemp("resume")
    task = _task()
    run = make_run(task, SEED, log_path=d / "full.jsonl")
    full = run.run()
    run.log.close()
    assert full.localized and full.actions > K + 1 and "S2" in full.path

    def dropping(task, true_pose, rng):
        return DropsAt(sim_backend(task, true_pose, rng), K)

    run = make_run(task, SEED, backend_factory=dropping, log_path=d / "cut.jsonl")
    cut = run.run()
    run.log.close()
    assert cut.final_state == "failed" and "connection to the robot lost" in cut.reason and cut.actions == K
    return d, full


def test_interrupted_log_has_the_executed_touches(runs):
    d, _ = runs
    rec = read_recording(d / "cut.jsonl")
    assert len(rec.steps) == K
    assert rec.start.seed == SEED and len(rec.start.task_fingerprint) == 64


def test_resumed_run_equals_the_uninterrupted_one(runs):
    d, full = runs
    task = _task()
    recording, seed, pose = load_for_resume(d / "cut.jsonl", task, None)
    assert seed == SEED
    assert pose is not None  # the logged true pose: the resumed run takes it
    run = make_run(task, seed, resume=recording, log_path=d / "resumed.jsonl")
    res = run.run()
    run.log.close()
    assert res.localized
    assert res.estimate == full.estimate  # exactly: same selections, same inference draws
    assert res.actions == full.actions and res.contacts == full.contacts and res.path == full.path
    assert res.true_pose == full.true_pose

    recs = read_records(d / "resumed.jsonl")
    assert recs[0].type == "start" and recs[0].resumed_from == str(d / "cut.jsonl") and recs[0].replayed_actions == K
    executed = [r for r in recs if r.type == "executed"]
    assert [r.replayed for r in executed] == [True] * K + [False] * (full.actions - K)
    # the replayed records are the original's (moves, observations and beliefs)
    orig = read_records(d / "full.jsonl")
    done = {r.i: r for r in orig if r.type == "executed"}
    for r in executed:
        assert (r.move, r.observation) == (done[r.i].move, done[r.i].observation)
    believed = {r.i: r.belief.estimate for r in orig if r.type == "action"}
    assert {r.i: r.belief.estimate for r in recs if r.type == "action"} == believed
    arcs = lambda rs: [(r.from_, r.to) for r in rs if r.type == "arc"]  # noqa: E731
    assert arcs(recs) == arcs(orig)


def test_resume_refuses_another_seed_or_task(runs):
    d, _ = runs
    with pytest.raises(ResumeError, match=f"recorded with --seed {SEED}, not 9"):
        load_for_resume(d / "cut.jsonl", _task(), 9)
    with pytest.raises(ResumeError, match="another task"):
        load_for_resume(d / "cut.jsonl", _task(["subtasks.S1.particles=2500", "subtasks.S2.particles=10000"]), None)
    with pytest.raises(ResumeError, match="already localized"):
        load_for_resume(d / "full.jsonl", _task(), None)


def test_a_tampered_log_is_caught_at_the_first_difference(runs, tmp_path):
    d, _ = runs
    lines = (d / "cut.jsonl").read_text().splitlines()
    out = []
    for line in lines:
        r = json.loads(line)
        if r["type"] == "executed" and r["i"] == 2:
            r["observation"]["stop"][0] += 0.01
        out.append(json.dumps(r))
    bad = tmp_path / "tampered.jsonl"
    bad.write_text("\n".join(out) + "\n")
    task = _task()
    recording, seed, pose = load_for_resume(bad, task, None)
    run = make_run(task, seed, resume=recording, log_path=tmp_path / "r.jsonl")
    with pytest.raises(ResumeError, match="diverged at action 2"):
        run.run()
    run.log.close()


def test_cli_resume(runs, tmp_path, capsys):
    d, full = runs
    args = [
        "run",
        str(TASK),
        "--resume",
        str(d / "cut.jsonl"),
        "--log",
        str(tmp_path / "cli.jsonl"),
        "--json",
        "--quiet",
    ] + [a for s in SETS for a in ("--set", s)]
    assert main(args) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["estimate"] == full.estimate and out["actions"] == full.actions
    assert main(args[:2] + ["--resume", str(d / "cut.jsonl"), "--seed", "9", "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("actsense: error:") and "--seed 2, not 9" in err and "\n" not in err
    assert main(["run", str(TASK), "--resume", str(tmp_path / "nope.jsonl"), "--quiet"]) == 2
    assert "no such run log" in capsys.readouterr().err


def test_dropped_link_resumed_over_tcp_equals_the_uninterrupted_remote_run(tmp_path):
    from actsense.engine.link.drivers.sim import SimDriver
    from linkutil import make_remote_run
    from actsense.engine.link.server import ProbeServer

    task = load_task(TASKS / "table2" / "v_block.yaml", ["subtasks.S.particles=2000"])[0]

    def serve():
        server = ProbeServer(SimDriver(task, seed=1), "127.0.0.1", 0).start()
        return server, f"{server.address[0]}:{server.address[1]}"

    server, addr = serve()
    try:
        run = make_remote_run(task, 1, addr, log_path=tmp_path / "u.jsonl")
        full = run.run()
        run.log.close()
    finally:
        server.close()
    assert full.localized and full.actions > 3

    def drop_link(run, rec):
        if rec.i == 3:
            run.backend.close()

    server, addr = serve()
    try:
        run = make_remote_run(task, 1, addr, log_path=tmp_path / "cut.jsonl", on_action=drop_link)
        cut = run.run()
        run.log.close()
        assert cut.final_state == "failed" and "connection" in cut.reason
        recording, seed, _ = load_for_resume(tmp_path / "cut.jsonl", task, None)
        run = make_remote_run(task, seed, addr, log_path=tmp_path / "resumed.jsonl", resume=recording)
        res = run.run()
        run.log.close()
        moves = server.stats.moves  # the server keeps the run's world: the 3 logged moves are not sent again
    finally:
        server.close()
    assert res.localized and res.estimate == full.estimate and res.actions == full.actions
    assert moves == full.actions
    replayed = [r.replayed for r in read_records(tmp_path / "resumed.jsonl") if r.type == "executed"]
    assert replayed == [True] * 3 + [False] * (full.actions - 3)


def test_a_selection_that_differs_while_replaying_executes_the_logged_move(runs):
    """On a wall clock a time-budgeted selector may choose otherwise during the replay: the
    logged move is what the robot did, so it is the one executed, and the record says so."""
    from types import SimpleNamespace

    from actsense.engine.run.resume import ResumeSource
    from actsense.primitives.selection import Selection

    d, _ = runs
    recording = read_recording(d / "cut.jsonl")

    class Robot(DropsAt):  # a real robot: never moved while replaying
        def execute(self, move):
            raise AssertionError("the robot moved during the replay")

    class Chooses:  # a selector source that picks ``pick`` next
        pick = None
        replaying = False

        def select(self, run, sub):
            return self.pick, {}

        def execute(self, run, move):
            return run.backend.execute(move)

    inner = Chooses()
    src = ResumeSource(recording, None, inner)
    run = SimpleNamespace(backend=Robot(None, 0))
    logged = recording.steps[0].move
    other = type(logged)(logged.waypoints + 0.02, logged.speeds, label="another touch")
    inner.pick = Selection(other, 7, {"t_alloc": 1.0})
    sel, _ = src.select(run, None)
    assert sel.action is logged and sel.candidates_evaluated == 7
    assert sel.info["selection_differed"] and sel.info["chose"] == "another touch" and sel.info["t_alloc"] == 1.0
    assert src.execute(run, sel.action) is recording.steps[0].obs and src.differed == [1]
    inner.pick = Selection(recording.steps[1].move, 1)
    same, _ = src.select(run, None)
    assert "selection_differed" not in same.info


def test_act_reason_resumes_exactly_on_the_cost_model_clock(tmp_path):
    """act-reason budgets time: on the deterministic cost-model clock its replayed choices are the
    original's, so no selection differs and the resumed run ends as the uninterrupted one."""
    task = load_task(TASKS / "table3" / "v_block_act_reason.yaml", ["subtasks.S.particles=3000"])[0]
    run = make_run(task, 4, log_path=tmp_path / "full.jsonl")
    full = run.run()
    run.log.close()
    run = make_run(
        task, 4, backend_factory=lambda t, p, r: DropsAt(sim_backend(t, p, r), 3), log_path=tmp_path / "cut.jsonl"
    )
    run.run()
    run.log.close()
    recording, seed, pose = load_for_resume(tmp_path / "cut.jsonl", task, None)
    run = make_run(task, seed, resume=recording, log_path=tmp_path / "res.jsonl")
    res = run.run()
    run.log.close()
    assert full.localized and res.estimate == full.estimate and res.actions == full.actions
    assert run.source.differed == []
