"""The CLI's exit codes tell the outcomes apart (docs/cli.md); progress animates only on a
terminal; the pre-commit hook runs the real command."""

from __future__ import annotations

import io
import shlex

import yaml

from actsense.engine.cli import main as cli
from actsense.engine.backends.sim import SimBackend
from actsense.engine.errors import BackendError
from conftest import ROOT, TASKS

FAST = ["--set", "subtasks.S.particles=2000", "--quiet"]
V_BLOCK = str(TASKS / "table2" / "v_block.yaml")


def test_codes_are_distinct():
    codes = [
        cli.EXIT_OK,
        cli.EXIT_NOT_LOCALIZED,
        cli.EXIT_INVALID,
        cli.EXIT_FAULT,
        cli.EXIT_INTERNAL,
        cli.EXIT_INTERRUPTED,
    ]
    assert len(set(codes)) == len(codes)


def test_not_localized_is_1(tmp_path, capsys):
    code = cli.main(["run", V_BLOCK, *FAST, "--set", "limits.max_actions=1", "--log", str(tmp_path / "r.jsonl")])
    assert code == cli.EXIT_NOT_LOCALIZED
    assert "NOT LOCALIZED (failed) after 1 actions" in capsys.readouterr().out


def test_invalid_task_and_usage_are_2(tmp_path, capsys):
    assert cli.main(["run", V_BLOCK, *FAST, "--set", "subtasks.S.space=Q"]) == cli.EXIT_INVALID
    assert "unknown space 'Q'" in capsys.readouterr().err
    assert cli.main(["run"]) == cli.EXIT_INVALID  # argparse: the task is missing
    assert cli.main(["validate", str(tmp_path / "nope.yaml")]) == cli.EXIT_INVALID


def test_a_backend_fault_during_the_run_is_3(tmp_path, monkeypatch, capsys):
    def broken(self, move):
        raise BackendError("the probe controller stopped answering")

    monkeypatch.setattr(SimBackend, "execute", broken)
    assert cli.main(["run", V_BLOCK, *FAST, "--log", str(tmp_path / "r.jsonl")]) == cli.EXIT_FAULT
    assert "actsense: fault: the probe controller stopped answering" in capsys.readouterr().err


def test_a_bug_is_4_without_a_traceback(tmp_path, monkeypatch, capsys):
    def buggy(self, move):
        raise ZeroDivisionError("oops")

    monkeypatch.setattr(SimBackend, "execute", buggy)
    monkeypatch.delenv("ACTSENSE_DEBUG", raising=False)
    assert cli.main(["run", V_BLOCK, *FAST, "--log", str(tmp_path / "r.jsonl")]) == cli.EXIT_INTERNAL
    err = capsys.readouterr().err
    assert "internal error: ZeroDivisionError: oops" in err and "Traceback" not in err


class _Stream(io.StringIO):
    def __init__(self, tty: bool) -> None:
        super().__init__()
        self.tty = tty

    def isatty(self) -> bool:
        return self.tty


class _Run:
    contacts = 2


def _records(n: int, switch_at: int):
    from actsense.engine.runlog.records import ActionRecord, Belief, SelectionInfo, Timing, WallTiming

    for i in range(1, n + 1):
        yield ActionRecord(
            i=i,
            subtask="S1" if i < switch_at else "S2",
            belief=Belief(
                estimate={"x": 0.5},
                mass_within=0.5,
                entropy=0.0,
                ess=10.0,
                resampled=False,
                recovered=False,
                refused=None,
            ),
            selection=SelectionInfo(candidates_evaluated=1),
            timing=Timing(
                select_s=0.0, update_s=0.0, exec_s=1.0, t=float(i), wall=WallTiming(select_s=0.0, update_s=0.0)
            ),
            particles=None,
        )


def test_progress_animates_in_place_only_on_a_terminal():
    tty, pipe = _Stream(True), _Stream(False)
    for stream in (tty, pipe):
        progress = cli._Progress(True, stream, every=10)
        for rec in _records(25, switch_at=14):
            progress(_Run(), rec)
        progress.end()
    assert tty.getvalue().count("\r\033[K") == 25 and tty.getvalue().endswith("\n")
    lines = pipe.getvalue().splitlines()
    assert "\r" not in pipe.getvalue()
    # the first action, every 10th, and entering S2
    assert [int(line.split("action")[1].split()[0]) for line in lines] == [1, 10, 14, 20]


def test_the_pre_commit_hook_runs_actsense_validate(capsys):
    (hook,) = yaml.safe_load((ROOT / ".pre-commit-hooks.yaml").read_text())
    assert hook["id"] == "actsense-validate" and hook["language"] == "python"
    program, *args = shlex.split(hook["entry"])
    assert program == "actsense"
    assert cli.main([*args, V_BLOCK]) == cli.EXIT_OK
    broken = str(ROOT / "tests" / "broken" / "unknown_space.yaml")
    assert cli.main([*args, V_BLOCK, broken]) == cli.EXIT_INVALID
    import re

    assert re.search(hook["files"], "tasks/table2/v_block.yaml") and not re.search(hook["files"], ".ci/config.yaml")


def test_a_run_the_backend_stops_with_a_fault_is_3(tmp_path, monkeypatch, capsys):
    """The run loop ends the run in `failed` on a BackendFault (and logs it): still exit 3."""
    from actsense.engine.backends.base import BackendFault

    def stopped(self, move):
        raise BackendFault("protective stop on the robot")

    monkeypatch.setattr(SimBackend, "execute", stopped)
    assert cli.main(["run", V_BLOCK, *FAST, "--log", str(tmp_path / "r.jsonl")]) == cli.EXIT_FAULT
    captured = capsys.readouterr()
    assert "NOT LOCALIZED (failed)" in captured.out
    assert "actsense: fault: protective stop on the robot" in captured.err
