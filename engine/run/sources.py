"""Where a run's moves come from: the subtask's selector, a recorded run (replay), or a resumed
run's logged prefix (``resume.py``). The run loop asks its source; it never asks a backend.

A source has three methods:

select(run, sub) -> (Selection, timing) : the move to execute next (``Selection.action`` None
                                          ends the run, with ``info["end"]`` as the reason)
execute(run, move) -> Observation       : carry the move out (the live backend's by default)
replaying                               : True while the moves are a recording's, not chosen
                                          now (the backend's operator signals wait until then)
"""

from __future__ import annotations

import time
from dataclasses import replace

from actsense.primitives.actions import GuardedMove, Observation
from actsense.primitives.selection import Selection


class SelectorSource:
    """The subtask's action selector chooses every move, charged to the run's clock."""

    replaying = False

    def select(self, run, sub) -> tuple[Selection, dict]:
        t0, w0 = run.clock.now(), time.perf_counter()
        with run.clock.computing():
            sel = sub.selector.select(
                run.belief, sub.actions, run.ctx, run.rng_selection, run.memory[sub.name].selector
            )
        if sel.action is None and "end" not in sel.info:  # the action space may say why it ran dry
            why = sub.actions.why_none(run.belief)
            if why:
                sel = replace(sel, info={**sel.info, "end": f"subtask {sub.name}: {why}"})
        return sel, {"select_s": run.clock.now() - t0, "select_wall_s": time.perf_counter() - w0}

    def execute(self, run, move: GuardedMove) -> Observation:
        return run.backend.execute(move)


class ReplaySource(SelectorSource):
    """A recorded run's moves, in order, from a backend that dictates them
    (capability ``dictates_moves``: ``backends/replay.py``); no selector runs."""

    replaying = True

    def select(self, run, sub) -> tuple[Selection, dict]:
        move, why = run.backend.next_move()
        info = {"replayed": why} if move is not None else {"end": why}
        return Selection(move, 0, info), {"select_s": 0.0, "select_wall_s": 0.0}
