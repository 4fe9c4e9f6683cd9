"""``Listener.on_move``: a listener hears of each move just before it goes to the backend, after
the record of the previous action's result (what `benchmark pace` times the first move by)."""

from __future__ import annotations

from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TASK = ROOT / "tasks" / "table2" / "v_block.yaml"


@pytest.fixture(scope="module")
def logged():
    """The order of a short run's records and move marks, and its result."""
    from actsense.engine.build.loader import load_task
    from actsense.engine.run.compose import compose_run
    from actsense.engine.run.listeners import Listener
    from actsense.engine.run.plan import RunPlan

    class Order(Listener):
        def __init__(self):
            self.events = []

        def on_record(self, run, record):
            self.events.append(record.type)

        def on_move(self, run, move):
            self.events.append(("move", run.actions))

    task = load_task(TASK, overrides=["subtasks.S.particles=4000"])[0]
    order = Order()
    res = compose_run(RunPlan(task, 3, listeners=(order,))).run()
    return order.events, res


def test_a_move_is_marked_before_it_is_sent(logged):
    events, res = logged
    moves = [e for e in events if isinstance(e, tuple)]
    assert [k for _, k in moves] == list(range(res.actions))  # before action k + 1 is counted
    executed = [i for i, e in enumerate(events) if e == "executed"]
    marks = [i for i, e in enumerate(events) if isinstance(e, tuple)]
    assert len(executed) == len(marks) and all(m < x for m, x in zip(marks, executed))
    assert all(m > x for m, x in zip(marks[1:], executed))  # the next move after the last result
