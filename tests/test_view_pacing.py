"""The live view draws while the robot moves: a run's feed marks each move it sends
(``Listener.on_move``), and the page's frame for an action waits for the next move (or
``hold_s``), so neither the render thread nor the browser takes CPU time from the run's
computing. A view fed from a log (no marks) draws at once. No browser needed."""

from __future__ import annotations

import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TASK = ROOT / "tasks" / "table2" / "v_block.yaml"


@pytest.fixture(scope="module")
def logged(tmp_path_factory):
    """The task and the records of a short run, with the order of records and move marks."""
    from actsense.engine.build.loader import load_task
    from actsense.engine.run.compose import compose_run
    from actsense.engine.run.listeners import Listener
    from actsense.engine.run.plan import RunPlan
    from actsense.engine.tools.view.feed import LogFollower

    class Order(Listener):
        def __init__(self):
            self.events = []

        def on_record(self, run, record):
            self.events.append(record.type)

        def on_move(self, run, move):
            self.events.append(("move", run.actions))

    task = load_task(TASK, overrides=["subtasks.S.particles=4000"])[0]
    log = tmp_path_factory.mktemp("pacing") / "run.jsonl"
    order = Order()
    res = compose_run(RunPlan(task, 3, log_path=str(log), listeners=(order,))).run()
    return task, LogFollower(log).read_new(), order.events, res


def test_a_move_is_marked_before_it_is_sent(logged):
    _, records, events, res = logged
    moves = [e for e in events if isinstance(e, tuple)]
    assert [k for _, k in moves] == list(range(res.actions))  # before action k + 1 is counted
    executed = [i for i, e in enumerate(events) if e == "executed"]
    marks = [i for i, e in enumerate(events) if isinstance(e, tuple)]
    assert len(executed) == len(marks) and all(m < x for m, x in zip(marks, executed))
    assert all(m > x for m, x in zip(marks[1:], executed))  # the next move after the last result


def _wait(cond, timeout=10.0) -> bool:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if cond():
            return True
        time.sleep(0.02)
    return False


def test_a_paced_view_draws_an_action_once_the_next_move_is_sent(logged):
    pytest.importorskip("viser", reason="viser is missing: pip install -e '.[view]'")
    from actsense.engine.tools.view.feed import DONE, MOVING
    from actsense.engine.tools.view.page import RunView

    task, records, _, _ = logged
    start = records[0]
    per_action = [[r for r in records if getattr(r, "i", None) == k] for k in (1, 2, 3)]
    view = RunView(task, port=0)
    view.hold_s = 4.0
    try:
        drawn = lambda: 0 if view._drawn is None else view._drawn[1]  # noqa: E731 (actions drawn)
        view.put(start)
        view.put(MOVING)  # the run sent its first move
        for r in per_action[0]:
            view.put(r)
        time.sleep(1.0)  # the run computes: nothing drawn of action 1
        assert drawn() == 0 and view._count() == 1
        view.put(MOVING)
        assert _wait(lambda: drawn() == 1, 3.0)
        for r in per_action[1]:
            view.put(r)
        t0 = time.monotonic()
        assert _wait(lambda: drawn() == 2, 10.0)  # no next move: drawn after hold_s all the same
        assert time.monotonic() - t0 >= 3.0
        for r in per_action[2]:
            view.put(r)
        view.put(DONE)  # the end draws at once
        assert _wait(lambda: drawn() == 3, 3.0)
    finally:
        view.close()


def test_a_view_fed_from_a_log_draws_at_once(logged):
    pytest.importorskip("viser", reason="viser is missing: pip install -e '.[view]'")
    from actsense.engine.tools.view.page import RunView

    task, records, _, _ = logged
    view = RunView(task, port=0)
    view.hold_s = 30.0
    try:
        for r in records[: 1 + len([r for r in records[1:] if getattr(r, "i", 99) <= 2])]:
            view.put(r)
        assert _wait(lambda: view._drawn is not None and view._drawn[1] == 2, 5.0)
    finally:
        view.close()
