"""Experiments: grid, statistics, results files, benches on Dask (serial = LocalCluster = a
separately started scheduler + worker), resume, Ctrl-C, a dying worker, report and plot."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from actsense.engine.cli.main import main
from actsense.engine.errors import ConfigError
from actsense.engine.experiments import executor
from actsense.engine.experiments.grid import expand, split_values
from actsense.engine.experiments.results import (
    group,
    identity,
    read_results,
    run_from_row,
    write_results,
)
from actsense.engine.experiments.stats import mean_ci, wilson
from actsense.engine.experiments.trials import Trial, run_trial
from scipy import stats as sst

from conftest import TASKS  # noqa: E402

_ENV_BEFORE = dict(os.environ)

ROOT = Path(__file__).resolve().parents[1]
SMALL = str(ROOT / "tasks/table2/solid_rectangle.yaml")
FAST = ("subtasks.S.particles=2000",)


# ------------------------------------------------------------------ pure parts


def test_grid_is_the_cartesian_product_with_slowdown_as_an_axis():
    pts = expand(["subtasks.S.particles=1000,2000", "subtasks.S.selection=random,sequential"], "1,4")
    assert len(pts) == 8
    assert pts[0] == {"compute_slowdown": 1.0, "subtasks.S.particles": "1000", "subtasks.S.selection": "random"}
    assert {(p["compute_slowdown"], p["subtasks.S.particles"], p["subtasks.S.selection"]) for p in pts} == {
        (c, n, s) for c in (1.0, 4.0) for n in ("1000", "2000") for s in ("random", "sequential")
    }
    assert expand([], None) == [{"compute_slowdown": 1.0}]
    assert [p["compute_slowdown"] for p in expand(["compute_slowdown=2,8"])] == [2.0, 8.0]
    assert split_values("1,[0.1, 0.2],{a: 1, b: 2}") == ["1", "[0.1, 0.2]", "{a: 1, b: 2}"]
    for bad in (["nopath"], ["a.b="], ["a=1,1"], ["compute_slowdown=-1"], ["compute_slowdown=x"]):
        with pytest.raises(ConfigError):
            expand(bad)
    with pytest.raises(ConfigError, match="also --compute-slowdown"):
        expand(["compute_slowdown=1,2"], "4")


def test_confidence_intervals_match_scipy():
    x = [1.0, 2.5, 3.0, 4.5, 2.0]
    m, h = mean_ci(x)
    lo, hi = sst.t.interval(0.95, len(x) - 1, loc=np.mean(x), scale=sst.sem(x))
    assert m == pytest.approx(np.mean(x)) and h == pytest.approx((hi - lo) / 2)
    assert mean_ci([3.0]) == (3.0, None) and mean_ci([]) == (None, None)
    # Wilson score interval, 8 of 10: (0.490, 0.943) (Newcombe 1998, method 3)
    lo, hi = wilson(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-3) and hi == pytest.approx(0.9433, abs=1e-3)
    assert wilson(0, 5)[0] == 0.0 and wilson(5, 5)[1] == 1.0 and wilson(0, 0) == (None, None)


def _fake_rows():
    rows = []
    for seed in range(3):
        rows.append(
            {
                "task": "t",
                "file": "/x/t.yaml",
                "settings": '{"compute_slowdown": 1.0}',
                "compute_slowdown": 1.0,
                "seed": seed,
                "selector": "random",
                "localized": seed != 1,
                "final_state": "localized",
                "reason": "",
                "target_error_m": 0.001 * (seed + 1),
                "mass_within": 0.85,
                "actions": 10 + seed,
                "contacts": 9,
                "second_contact_s": None if seed == 2 else 3.5,
                "total_s": 30.0 + seed,
                "execution_s": 28.0,
                "compute_s": 2.0 + seed,
                "recoveries": 0,
                "path": "S -> localized",
                "policy": None,
                "log": f"/x/t-{seed}.jsonl",
                "estimate": json.dumps({"x": 0.5, "y": 0.01}),
                "true_pose": json.dumps({"x": 0.5}),
                "target_estimate": json.dumps([0.5, 0.0, 0.1]),
                "particles": json.dumps({"S": 2000}),
                "compute_per_action_s": json.dumps([0.1, 0.2]),
                "error": None,
                "wall_s": 1.5,
                "custom_field": json.dumps({"nees": 1.2}),
            }
        )
    rows.append({**rows[0], "seed": 7, "error": "internal error: boom", "localized": None})
    return rows


@pytest.mark.parametrize("ext", [".csv", ".parquet"])
def test_results_round_trip(tmp_path, ext):
    rows = _fake_rows()
    path = write_results(tmp_path / f"r{ext}", rows)
    back = read_results(path)
    assert [r["seed"] for r in back] == [0, 1, 2, 7]
    for a, b in zip(rows, back):
        # CSV has no null: an empty text reads back as None
        assert {k: v for k, v in a.items() if v not in (None, "")} == {
            k: v for k, v in b.items() if v not in (None, "")
        }
    run = run_from_row(back[0])
    assert run["time"] == {"total_s": 30.0, "execution_s": 28.0, "compute_s": 2.0}
    assert run["estimate"] == {"x": 0.5, "y": 0.01} and run["path"] == ["S", "localized"]
    assert run["custom_field"] == {"nees": 1.2}
    (g,) = group(back)
    assert len(g["runs"]) == 3 and g["errors"] == [{"seed": 7, "error": "internal error: boom"}]


def test_summary_carries_confidence_intervals():
    from actsense.engine.experiments.summary import format_table, summarize

    (g,) = group(_fake_rows())
    s = summarize(g)
    assert s["trials"] == 3 and s["localized"] == 2 and s["errors"] == 1
    assert s["success_rate_ci95"] == pytest.approx(list(wilson(2, 3)))
    assert s["total_time_ci95_s"] == pytest.approx(mean_ci([30.0, 31.0, 32.0])[1])
    assert s["target_error_ci95_m"] == pytest.approx(mean_ci([0.001, 0.003])[1])
    text = format_table([s])
    assert "2/3 (1 err)" in text and "±" in text


def test_missing_extra_is_one_line_naming_it(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "pyarrow", None)
    monkeypatch.setitem(sys.modules, "pyarrow.parquet", None)
    with pytest.raises(ConfigError, match=r"pip install 'actsense\[report\]'"):
        write_results(tmp_path / "r.parquet", _fake_rows())


# ------------------------------------------------------------------ trials on Dask


def _trials(log_dir: Path, seeds=range(2)) -> list[Trial]:
    # compute_slowdown 0: the run clock charges motion only, so that a run's times are a pure
    # function of its seed too (with 1, compute is charged at this machine's wall-clock speed)
    return [
        Trial(
            file=SMALL,
            seed=s,
            settings=(("compute_slowdown", 0.0),),
            base_overrides=FAST,
            log_dir=str(log_dir),
            index=i,
        )
        for i, s in enumerate(seeds)
    ]


def _run(trials, **where) -> dict:
    rows = []
    executor.run(trials, rows.append, **where)
    return {r["seed"]: r for r in rows}


@pytest.fixture(scope="module")
def serial_rows(tmp_path_factory):
    d = tmp_path_factory.mktemp("serial")
    return _run(_trials(d), workers=1), d


@pytest.fixture(scope="module")
def local_client():
    with executor.dask_client(workers=2, retries=2) as client:
        yield client


@pytest.fixture(scope="module")
def local_rows(tmp_path_factory, local_client):
    d = tmp_path_factory.mktemp("local")
    trials = list(reversed(_trials(d)))  # another order, and two trials share a worker
    rows = []
    executor.run_dask(trials, rows.append, client=local_client)
    return {r["seed"]: r for r in rows}


def test_parallel_equals_serial_trial_by_trial(serial_rows, local_rows):
    serial, _ = serial_rows
    assert sorted(serial) == sorted(local_rows) == [0, 1]
    for seed in serial:
        assert serial[seed]["error"] is None, serial[seed]["error"]
        assert identity(serial[seed]) == identity(local_rows[seed]), f"seed {seed}"
    assert len({serial[s]["actions"] for s in serial} | {serial[s]["total_s"] for s in serial}) > 1  # not all alike


def _worker_settings():
    import os

    import dask
    import numba

    return {
        "malloc_trim": os.environ.get("MALLOC_TRIM_THRESHOLD_"),
        "numba_threads": int(numba.config.NUMBA_NUM_THREADS),
        "profile": dask.config.get("distributed.worker.profile.enabled"),
        "gil_monitor": dask.config.get("distributed.admin.system-monitor.gil.enabled"),
        "tick": dask.config.get("distributed.admin.tick.interval"),
        "preloaded": "actsense.engine.experiments.worker_preload" in __import__("sys").modules,
    }


def test_local_workers_run_trials_as_fast_as_this_process_would(local_client):
    """What made a trial 1.6x slower on a worker: glibc's dynamic mmap threshold turned off by
    distributed's MALLOC_TRIM_THRESHOLD_, the profiler, the GIL monitor and the event loop's
    20 ms health check taking the GIL, numba's threads oversubscribing the cores; and the
    engine imported once per worker."""
    settings = local_client.run(_worker_settings)
    assert len(settings) == 2
    for s in settings.values():
        assert s == {
            "malloc_trim": None,
            "numba_threads": 1,
            "profile": False,
            "gil_monitor": False,
            "tick": "1s",
            "preloaded": True,
        }
    # this process's own environment is as it was
    assert os.environ.get("MALLOC_TRIM_THRESHOLD_") == _ENV_BEFORE.get("MALLOC_TRIM_THRESHOLD_")
    assert os.environ.get("NUMBA_NUM_THREADS") == _ENV_BEFORE.get("NUMBA_NUM_THREADS")


def test_a_process_loads_a_task_once_and_again_when_its_file_changes(tmp_path):
    from actsense.engine.experiments.trials import load_cached

    src = TASKS / "table2" / "v_block.yaml"
    f = tmp_path / "v.yaml"
    text = src.read_text().replace("../meshes/", str((src.parent / "../meshes").resolve()) + "/")
    f.write_text(text)
    a = load_cached(str(f), [])
    assert load_cached(str(f), []) is a  # the same task object for every seed
    assert load_cached(str(f), ["subtasks.S.particles=3000"]) is not a
    f.write_text(text.replace("particles: 20000", "particles: 4000"))  # an edit: another size
    b = load_cached(str(f), [])
    assert b is not a and b.subtasks["S"].particles == 4000


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_separate_scheduler_and_worker_give_the_local_results(tmp_path, local_rows):
    dask_cli = str(Path(sys.executable).parent / "dask")
    sched_file = tmp_path / "scheduler.json"
    env = {**os.environ, "NUMBA_NUM_THREADS": "1", "DASK_LOGGING__DISTRIBUTED": "error"}
    procs = [
        subprocess.Popen(
            [
                dask_cli,
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                "0",
                "--no-dashboard",
                "--scheduler-file",
                str(sched_file),
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
        )
    ]
    try:
        deadline = time.monotonic() + 60
        address = None
        while address is None and time.monotonic() < deadline:  # the file appears before it is written
            try:
                address = json.loads(sched_file.read_text())["address"]
            except (OSError, ValueError, KeyError):
                time.sleep(0.2)
        assert address, f"the dask scheduler wrote no address to {sched_file} within 60 s"
        procs.append(
            subprocess.Popen(
                [
                    dask_cli,
                    "worker",
                    address,
                    "--nthreads",
                    "1",
                    "--nworkers",
                    "1",
                    "--no-dashboard",
                    "--host",
                    "127.0.0.1",
                    "--worker-port",
                    str(_free_port()),
                ],
                env=env,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
            )
        )
        remote = _run(_trials(tmp_path / "logs"), scheduler=address)
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
    assert sorted(remote) == [0, 1]
    for seed, row in remote.items():
        assert row["error"] is None, row["error"]
        assert identity(row) == identity(local_rows[seed]), f"seed {seed}"


def test_unreachable_scheduler_is_one_clear_error():
    with pytest.raises(ConfigError, match="cannot reach a Dask scheduler"):
        executor.run(
            _trials(Path("/tmp"))[:1], lambda r: None, scheduler=f"tcp://127.0.0.1:{_free_port()}", connect_timeout=2
        )


def die_once(trial: Trial) -> dict:
    """Kill this worker process the first time a trial runs; run it normally when retried."""
    marker = Path(trial.log_dir) / f"died-{trial.seed}"
    if trial.seed == 1 and not marker.exists():  # (the other trial may share the worker: it is retried too)
        marker.write_text("x")
        os._exit(1)
    return run_trial(trial)


def test_a_dying_worker_loses_only_its_trial(tmp_path, serial_rows, local_client):
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    serial, _ = serial_rows
    rows = []
    executor.run_dask(_trials(tmp_path), rows.append, client=local_client, retries=2, function=die_once)
    assert (tmp_path / "died-1").exists()
    by_seed = {r["seed"]: r for r in rows}
    assert sorted(by_seed) == [0, 1]
    for seed, row in by_seed.items():
        assert row["error"] is None and identity(row) == identity(serial[seed])


def tagged(trial: Trial) -> dict:
    """run_trial, and which process ran it (slowly in the test's own process, so that the
    worker, up after a second or two, gets some of the trials)."""
    if os.environ.get("ACTSENSE_TEST_MAIN_PID") == str(os.getpid()):
        time.sleep(1.0)
    return {**run_trial(trial), "pid": os.getpid()}


def test_this_process_and_its_cluster_run_the_bench_as_serial(tmp_path, monkeypatch):
    """workers=2 on this machine: this process and one worker process share the queue; every
    trial's row is the serial one, and both ran some (the worker starts while this process works)."""
    import cloudpickle

    monkeypatch.setenv("ACTSENSE_TEST_MAIN_PID", str(os.getpid()))
    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    seeds = range(6)
    serial = _run(_trials(tmp_path / "s", seeds), workers=1)
    rows = []
    executor.run_local(_trials(tmp_path / "h", seeds), rows.append, workers=2, function=tagged)
    by_seed = {r["seed"]: r for r in rows}
    assert len(rows) == 6 and sorted(by_seed) == list(seeds)  # each trial delivered once
    pids = {r.pop("pid") for r in rows}
    for seed, row in by_seed.items():
        assert row["error"] is None and identity(row) == identity(serial[seed]), f"seed {seed}"
    assert os.getpid() in pids and len(pids) == 2
    assert os.environ.get("NUMBA_NUM_THREADS") == _ENV_BEFORE.get("NUMBA_NUM_THREADS")


class _FakeFuture:
    def __init__(self, key):
        self.key = key


def test_a_trial_queued_on_a_worker_is_taken_back_once():
    """With nothing left in the queue, this process takes the trial still waiting behind
    another on a worker (cancelled there) and its cancelled future gives no second row."""
    import distributed

    trials = _trials(Path("/tmp"), range(3))
    feeder = executor._Feeder(distributed, [], run_trial, processes=1, retries=0)
    cancelled = []
    feeder.client = type("C", (), {"cancel": lambda self, futs, force: cancelled.extend(futs)})()
    futs = [_FakeFuture(f"k{i}") for i in range(2)]
    feeder.inflight = {f.key: (t, f) for f, t in zip(futs, trials)}
    assert feeder.take() is trials[1] and cancelled == [futs[1]]  # the last submitted
    assert feeder.take() is None  # the running one stays with its worker
    feeder._done(futs[1])  # the cancelled future's callback
    rows = []
    feeder.deliver(rows.append, block=False)
    assert rows == [] and list(feeder.inflight) == ["k0"] and feeder.finished.empty()
    feeder.pending.append(trials[2])
    assert feeder.take() is trials[2]  # the queue comes first


def test_without_a_cluster_this_process_runs_every_trial(tmp_path, monkeypatch, serial_rows):
    @contextlib.contextmanager
    def no_cluster(*a, **k):
        raise OSError("no ports left")
        yield

    monkeypatch.setattr(executor, "dask_client", no_cluster)
    serial, _ = serial_rows
    rows = []
    executor.run_local(_trials(tmp_path), rows.append, workers=2)
    assert {r["seed"]: identity(r) for r in rows} == {s: identity(r) for s, r in serial.items()}


def interrupted_here(trial: Trial) -> dict:
    if os.environ.get("ACTSENSE_TEST_MAIN_PID") == str(os.getpid()) and trial.seed >= 1:
        raise KeyboardInterrupt
    return run_trial(trial)


def test_ctrl_c_in_this_process_closes_its_cluster(tmp_path, monkeypatch):
    import cloudpickle

    cloudpickle.register_pickle_by_value(sys.modules[__name__])
    monkeypatch.setenv("ACTSENSE_TEST_MAIN_PID", str(os.getpid()))
    rows = []
    with pytest.raises(KeyboardInterrupt):
        executor.run_local(_trials(tmp_path, range(4)), rows.append, workers=2, function=interrupted_here)
    assert all(r["error"] is None for r in rows)
    assert not [t for t in __import__("threading").enumerate() if t.name == "actsense-cluster"]


def test_bench_scaling_alternates_serial_and_parallel(tmp_path, capsys):
    """--repeat 2: two serial and two parallel benches, alternating; each pair's speed-up and
    their mean with its interval; every trial identical both ways."""
    code = main(["benchmark", "bench-scaling", SMALL, "--seeds", "2", "--workers", "2", "--repeat", "2",
                 "--set", FAST[0], "--json", "--log-dir", str(tmp_path)])  # fmt: skip
    out = json.loads(capsys.readouterr().out)
    assert code == 0 and out["identical"] and out["repeat"] == 2 and len(out["pairs"]) == 2
    assert all(p["serial_s"] > 0 and p["parallel_s"] > 0 and p["identical"] for p in out["pairs"])
    assert out["speedup"] == pytest.approx(np.mean([p["speedup"] for p in out["pairs"]]))
    assert out["serial_s"] == pytest.approx(np.mean([p["serial_s"] for p in out["pairs"]]))
    assert out["speedup_ci95"][0] <= out["speedup"] <= out["speedup_ci95"][1]
    assert out["ran_on"] == "this process + a Dask LocalCluster of 1 worker"


# ------------------------------------------------------------------ the bench command


def _bench(tmp_path, *extra) -> int:
    return main(
        ["bench", SMALL, "--set", FAST[0], "--workers", "1", "--quiet", "--log-dir", str(tmp_path / "logs"), *extra]
    )


def test_bench_writes_rows_and_summary_and_resumes(tmp_path, capsys):
    results = tmp_path / "r.csv"
    assert _bench(tmp_path, "--seeds", "2", "--results", str(results)) == 0
    rows = read_results(results)
    assert [r["seed"] for r in rows] == [0, 1]
    summary = json.loads((tmp_path / "r.summary.json").read_text())
    assert summary["tasks"][0]["trials"] == 2 and summary["tasks"][0]["success_rate_ci95"][1] == 1.0
    first = {r["seed"]: identity(r) for r in rows}
    capsys.readouterr()
    assert (
        main(
            [
                "bench",
                SMALL,
                "--set",
                FAST[0],
                "--workers",
                "1",
                "--log-dir",
                str(tmp_path / "logs"),
                "--seeds",
                "3",
                "--resume",
                str(results),
            ]
        )
        == 0
    )
    err = capsys.readouterr().err
    assert "resume: 2 trials already in the results, 1 to run" in err and "[1/1]" in err
    rows = read_results(results)
    assert [r["seed"] for r in rows] == [0, 1, 2]
    assert {r["seed"]: identity(r) for r in rows if r["seed"] < 2} == first
    assert not (tmp_path / "r.csv.partial.jsonl").exists()


def test_ctrl_c_keeps_the_finished_trials(tmp_path, monkeypatch, capsys):
    real = executor.run_trial
    calls = []

    def interrupted_after_one(trial):
        if calls:
            raise KeyboardInterrupt
        calls.append(trial)
        return real(trial)

    monkeypatch.setattr(executor, "run_trial", interrupted_after_one)
    results = tmp_path / "r.csv"
    assert _bench(tmp_path, "--seeds", "3", "--results", str(results)) == 130
    assert "finish with --resume" in capsys.readouterr().err
    assert [r["seed"] for r in read_results(results)] == [0]


def test_a_bad_grid_value_stops_before_anything_runs(tmp_path, capsys):
    assert _bench(tmp_path, "--seeds", "1", "--grid", "subtasks.S.particles=1000,-5") == 2  # an invalid task
    err = capsys.readouterr().err
    assert "particles" in err and "Traceback" not in err
    assert not list(tmp_path.rglob("*.jsonl"))


# ------------------------------------------------------------------ pictures


def _not_blank(path: Path) -> None:
    from PIL import Image

    img = np.asarray(Image.open(path).convert("RGB"), dtype=float)
    assert img.shape[0] > 100 and img.shape[1] > 100, path
    assert img.std() > 10, f"{path.name} looks blank"
    colours = np.unique(img.reshape(-1, 3)[:: max(1, img.size // 60000)], axis=0)
    assert len(colours) > 20, f"{path.name} has {len(colours)} colours"


def test_report_makes_every_plot(tmp_path, serial_rows):
    from actsense.engine.experiments.report import build_report

    serial, _ = serial_rows
    rows = list(serial.values())
    # the same finished runs, labelled as the Table 3 selectors and at a second slowdown: the
    # report lays out whatever it is given (the runs and their logs are real)
    for name, sel in (("table3_v_block_random", "random"), ("table3_v_block_act_reason", "act_reason")):
        for sd in (1.0, 4.0):
            rows += [
                {
                    **r,
                    "task": name,
                    "selector": sel,
                    "file": f"/t3/{name}.yaml",
                    "settings": json.dumps({"compute_slowdown": sd}),
                    "compute_slowdown": sd,
                }
                for r in serial.values()
            ]
    write_results(tmp_path / "r.csv", rows)
    res = build_report([str(tmp_path / "r.csv")], tmp_path / "rep")
    assert set(res["plots"]) == {
        "success.png",
        "error.png",
        "cdf_time.png",
        "table2.png",
        "table3.png",
        "fig9_mass_within.png",
    }
    for name in res["plots"]:
        _not_blank(tmp_path / "rep" / name)
    page = (tmp_path / "rep" / "index.html").read_text()
    md = (tmp_path / "rep" / "report.md").read_text()
    for text in (page, md):
        assert "Table 2" in text and "Table 3" in text and "Obj_SR" in text and "40.1" in text
        for name in res["plots"]:
            assert name in text


def test_plot_of_a_fig8_run(tmp_path):
    from actsense.engine.experiments.plot import make_pictures
    from actsense.engine.runlog.jsonl import read_records

    log = tmp_path / "fig8.jsonl"
    assert (
        main(
            [
                "run",
                str(ROOT / "tasks/fig8/v_block_decoupled.yaml"),
                "--seed",
                "2",
                "--quiet",
                "--log",
                str(log),
                "--set",
                "subtasks.S2.particles=3000",
                "--set",
                "subtasks.S1.particles=2000",
            ]
        )
        == 0
    )
    actions = [r for r in read_records(log) if r.type == "action"]
    res = make_pictures(str(log), tmp_path / "pics", fps=4)
    assert len(res["frames"]) == len(actions) >= 3
    assert {r.subtask for r in actions} == {"S1", "S2"}
    for f in (res["frames"][0], res["frames"][-1], res["progress"]):
        _not_blank(Path(f))
    import imageio.v2 as imageio

    frames = imageio.mimread(res["gif"])
    assert len(frames) == len(actions)
    assert np.abs(frames[0].astype(float) - frames[-1].astype(float)).mean() > 1.0  # the picture changes
    assert res["particles"] == any(r.particles for r in actions)
    from PIL import Image

    with Image.open(res["gif"]) as gif:  # --fps 4: 250 ms a frame, the last held 3 s
        delays = []
        for k in range(gif.n_frames):
            gif.seek(k)
            delays.append(gif.info["duration"])
    assert delays == [250] * (len(actions) - 1) + [3000]


def test_plot_and_report_errors_are_one_line(tmp_path, capsys):
    bad = tmp_path / "bad.jsonl"
    bad.write_text('{"type": "action"}\n')
    assert main(["plot", str(bad), "-o", str(tmp_path / "o")]) == 2
    assert main(["report", str(tmp_path / "missing.csv"), "-o", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(line.startswith("actsense: error:") for line in err)


def test_progress_bar_and_plain_lines():
    import io

    from actsense.engine.experiments.progress import Progress

    ok = {
        "task": "t",
        "seed": 0,
        "localized": True,
        "actions": 5,
        "target_error_m": 0.001,
        "total_s": 9.0,
        "settings": "{}",
    }
    bad = {**ok, "seed": 1, "localized": False}
    err = {"task": "t", "seed": 2, "error": "boom", "settings": "{}"}
    out = io.StringIO()
    bar = Progress(stream=out, live=True)
    bar.start(3)
    for row in (ok, bad, err):
        bar.update(row)
    bar.close()
    text = out.getvalue()
    assert "3/3" in text and "failures 2" in text and "ERROR boom" in text
    out = io.StringIO()
    plain = Progress(stream=out)  # not a terminal: one line per trial
    plain.start(2)
    plain.update(ok)
    plain.update(bad)
    lines = out.getvalue().splitlines()
    assert lines[0].startswith("[1/2] t seed 0: ok") and "failures 0" in lines[0]
    assert lines[1].startswith("[2/2] t seed 1: FAIL") and "failures 1" in lines[1]


BLOCK_EXTRAS = """
import sys
class _Block:
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in {"dask", "distributed", "pyarrow", "matplotlib", "imageio", "PIL", "rich"}:
            raise ImportError(f"blocked: {name}")
sys.meta_path.insert(0, _Block())
from actsense.engine.cli.main import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_the_base_install_benches_serially_and_names_the_missing_extras(tmp_path):
    def run(*args):
        return subprocess.run(
            [sys.executable, "-c", BLOCK_EXTRAS, *args],
            check=False,
            capture_output=True,
            text=True,
            timeout=300,
            cwd=tmp_path,
        )

    p = run("bench", SMALL, "--set", FAST[0], "--seeds", "1", "--set", "limits.max_actions=3", "--log-dir", "logs")
    assert "dask is not installed: running the trials one after another" in p.stderr, p.stderr
    assert "Traceback" not in p.stderr
    (results,) = (tmp_path / "logs").glob("results-*.csv")  # CSV: no pyarrow
    assert [r["seed"] for r in read_results(results)] == [0]
    for args, extra in (
        (["bench", SMALL, "--workers", "2", "--seeds", "1"], "dask"),
        (["report", str(results), "-o", "rep"], "report"),
    ):
        p = run(*args)
        assert p.returncode == 2 and p.stderr.strip().count("\n") == 0, p.stderr
        assert f"pip install 'actsense[{extra}]'" in p.stderr


def test_welch_difference_matches_scipy():
    from actsense.engine.experiments.stats import diff_ci

    a, b = [40.0, 38.5, 45.0, 41.2, 39.9], [60.0, 55.5, 63.2, 58.1]
    d, h = diff_ci(a, b)
    res = sst.ttest_ind(a, b, equal_var=False)
    lo, hi = res.confidence_interval(0.95)
    assert d == pytest.approx(np.mean(a) - np.mean(b)) and h == pytest.approx((hi - lo) / 2)


ONE_TRIAL = """
import json, sys
from actsense.engine.experiments.trials import Trial, run_trial
row = run_trial(Trial(file=sys.argv[1], seed=0, settings=(("compute_slowdown", 0.0),),
                      base_overrides=("limits.max_actions=3",)))
print(json.dumps({k: v for k, v in row.items() if k not in ("wall_s", "compute_per_action_s", "log")}))
"""


@pytest.mark.slow
def test_a_trial_is_the_same_with_any_number_of_blas_threads():
    """20,000 particles: the belief's weighted means are large enough matrix products for BLAS
    to split them across threads (which rounds differently) unless the trial pins one thread."""
    task = str(ROOT / "tasks/table2/cylinder_box.yaml")
    out = []
    for n in ("1", "2"):
        env = {**os.environ, "OPENBLAS_NUM_THREADS": n, "OMP_NUM_THREADS": n, "MKL_NUM_THREADS": n}
        p = subprocess.run(
            [sys.executable, "-c", ONE_TRIAL, task], check=False, capture_output=True, text=True, env=env, timeout=300
        )
        assert p.returncode == 0, p.stderr
        out.append(json.loads(p.stdout))
    assert out[0]["error"] is None and out[0] == out[1]
