"""The benchmarks find the bundled tasks and meshes from any working directory."""

from __future__ import annotations

import os

from actsense.engine.tools.benchmarks import clock, geometry, pace, physics


def test_default_task_files_exist_from_another_directory(tmp_path):
    here = os.getcwd()
    os.chdir(tmp_path)
    try:
        for path, _ in clock.DEFAULT_TASKS:
            assert (clock.ROOT / path).is_file(), path
        assert pace.RUN_TASK.is_file()
        assert (physics._tasks_dir() / "table2" / "solid_rectangle.yaml").is_file()
        assert geometry.bundled_meshes(), "no bundled mesh found"
    finally:
        os.chdir(here)


def test_default_task_arguments_name_files_that_exist_from_another_directory(tmp_path, monkeypatch):
    import argparse
    import importlib

    monkeypatch.chdir(tmp_path)
    for name in ("validate", "link"):
        module = importlib.import_module(f"actsense.engine.tools.benchmarks.{name}")
        bench = next(v for v in vars(module).values() if type(v).__name__ == "Benchmark")
        p = argparse.ArgumentParser()
        bench.add_arguments(p)
        args = p.parse_args([])
        files = args.files if name == "validate" else [args.task]
        assert all(os.path.isfile(f) for f in files), (name, files)


def test_pace_times_a_bench_that_ends_with_an_unlocalized_trial(monkeypatch, tmp_path):
    """A bench's exit 1 (some trial not localized) is a result the timing still holds; any
    other failing exit status stops the benchmark with a message naming what was timed."""
    import sys

    import pytest

    from actsense.engine.errors import ActsenseError
    from actsense.engine.tools.benchmarks import pace

    assert pace._wall([sys.executable, "-c", "import sys; sys.exit(1)"], "a bench", ok=(0, 1)) >= 0.0
    with pytest.raises(ActsenseError, match=r"a bench failed \(exit 2\)"):
        pace._wall([sys.executable, "-c", "import sys; sys.exit(2)"], "a bench", ok=(0, 1))
    seen = {}
    monkeypatch.setattr(pace, "_wall", lambda cmd, what, ok=(0,): seen.setdefault("ok", ok) and 1.0)
    pace.table2_s(1, tmp_path)
    assert set(seen["ok"]) == {0, 1}
