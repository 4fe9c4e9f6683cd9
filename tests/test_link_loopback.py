"""`actsense serve --driver sim` in one process, `actsense run --backend tcp://` in another: the
same observations and estimate as the in-process simulator run with the same seed."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from actsense.engine.build.loader import load_task
from actsense.engine.runlog.jsonl import read_records
from actsense.engine.run.compose import make_run
from conftest import ROOT, TASKS
from serving import serving

TASK_FILE = TASKS / "table2" / "v_block.yaml"
FAST = ["--set", "subtasks.S.particles=5000"]


def test_loopback_run_equals_the_in_process_run(tmp_path):
    seed = 4
    args = ["--driver", "sim", "--task", str(TASK_FILE), "--seed", str(seed), *FAST]
    with serving(args, ROOT) as (address, serve):
        remote_log = tmp_path / "remote.jsonl"
        out = subprocess.run(
            [
                sys.executable,
                "-m",
                "actsense.engine.cli.main",
                "run",
                str(TASK_FILE),
                "--seed",
                str(seed),
                "--backend",
                f"tcp://{address}",
                "--json",
                "--quiet",
                "--log",
                str(remote_log),
                *FAST,
            ],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=300,
        )
        assert out.returncode == 0, out.stderr
        remote = json.loads(out.stdout)
    assert serve.returncode == 0  # SIGTERM: a clean stop

    task = load_task(TASK_FILE, [FAST[1]])[0]
    local_log = tmp_path / "local.jsonl"
    run = make_run(task, seed, log_path=local_log)
    local = run.run().to_dict()
    run.log.close()

    assert remote["localized"] and local["localized"]
    assert remote["estimate"] == local["estimate"]
    assert remote["true_pose"] == local["true_pose"]  # the sim driver reported its ground truth
    assert remote["target_error_m"] == local["target_error_m"]
    assert remote["actions"] == local["actions"] and remote["contacts"] == local["contacts"]
    obs = lambda path: [r.observation for r in read_records(path) if r.type == "executed"]  # noqa: E731
    assert obs(remote_log) == obs(local_log) and len(obs(local_log)) == remote["actions"]
    print(
        f"\n[link loopback] seed {seed}: {remote['actions']} actions, estimate {remote['estimate']}, "
        f"target error {remote['target_error_m'] * 1000:.3f} mm, equal to the in-process run"
    )


PHYSICS_TASK = TASKS / "physics" / "solid_rectangle.yaml"
PHYSICS_FAST = ["--set", "subtasks.S.particles=5000"]


def test_a_physics_task_behind_serve_driver_physics_runs_as_in_process(tmp_path):
    """The task's physics guard (force_threshold 2 N) is the guard the link sends: with the link's
    own default (5 N) the server's probe averaged other force samples at the first contact and
    every later touch parted from the in-process run."""
    pytest.importorskip("pybullet", reason="the physics extra")
    seed = 3

    def run(*backend, log):
        cmd = [sys.executable, "-m", "actsense.engine.cli.main", "run", str(PHYSICS_TASK), "--seed", str(seed)]
        out = subprocess.run(
            [*cmd, *backend, "--json", "--quiet", "--log", str(log), *PHYSICS_FAST],
            capture_output=True,
            text=True,
            cwd=ROOT,
            timeout=300,
        )
        assert out.returncode == 0, out.stderr
        return json.loads(out.stdout)

    def touches(path):
        return [
            {**r.observation.model_dump(), "info": None, "move": r.move.model_dump()}
            for r in read_records(path)
            if r.type == "executed"
        ]

    local = run("--backend", "physics", log=tmp_path / "local.jsonl")
    args = ["--driver", "physics", "--task", str(PHYSICS_TASK), "--seed", str(seed), *PHYSICS_FAST]
    with serving(args, ROOT) as (address, _):
        remote = run("--backend", f"tcp://{address}", log=tmp_path / "remote.jsonl")
    assert remote["contacts"] >= 2
    assert touches(tmp_path / "remote.jsonl") == touches(tmp_path / "local.jsonl")
    assert remote["estimate"] == local["estimate"] and remote["actions"] == local["actions"]
