"""One trial: a pure function of (task file, overrides, settings, seed) -> one result row.

The trial builds a fresh run in the process that runs it, so its result never depends on the
worker, the order, or what ran before it there. The loaded task graph is immutable (a run keeps
all it changes in its own state: ``session.make_run``), so a process loads each (file,
overrides) once and reuses it for every seed (``load_cached``): a bench's trials then pay the
task's loading and warm-up once per worker, not once per trial.
"""

from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from actsense.primitives.errors import ActsenseError
from threadpoolctl import threadpool_limits

from actsense.engine.errors import SpecError
from actsense.engine.experiments.grid import SLOWDOWN, overrides_of


@dataclass(frozen=True)
class Trial:
    """What one trial runs. ``file`` and ``log_dir`` are absolute (a remote worker has another
    working directory); ``settings`` is the grid point ({path: value, "compute_slowdown": f})."""

    file: str
    seed: int
    settings: tuple = ()  # ((path, value), ...) in grid order
    base_overrides: tuple = ()  # --set items, applied before the grid's
    log_dir: str | None = None
    backend: str = ""  # --backend text; "" = the task file's own backend
    index: int = field(default=0, compare=False)  # its place in the bench (for ordering)

    @property
    def settings_dict(self) -> dict:
        return dict(self.settings)

    @property
    def compute_slowdown(self) -> float:
        return float(self.settings_dict.get(SLOWDOWN, 1.0))

    @property
    def overrides(self) -> list[str]:
        return list(self.base_overrides) + overrides_of(self.settings_dict)

    @property
    def settings_json(self) -> str:
        """The trial's settings as one canonical string: --set items and the grid point."""
        d = {k.split("=", 1)[0]: k.split("=", 1)[1] for k in self.base_overrides}
        d.update(self.settings_dict)
        return json.dumps(d, sort_keys=True)

    @property
    def key(self) -> tuple[str, str, int]:
        """Identifies the trial across benches (resume)."""
        return (self.file, self.settings_json, int(self.seed))

    @property
    def name(self) -> str:
        """A stable short name, '<task name>-<hash of settings>-seedN': led by the task's `name:`
        as `actsense run`'s logs are (`<task name>-seedN-<time>-<pid>`), so that a bench's logs
        and a run's of the same task sort together."""
        from actsense.engine.spec.safe_names import safe_component

        digest = hashlib.sha1(self.settings_json.encode()).hexdigest()[:8]
        return f"{safe_component(task_name(self.file, self.overrides))}-{digest}-seed{self.seed}"


_NAMES: dict = {}  # (file, overrides, file state) -> the task's name


def task_name(file: str, overrides: list[str]) -> str:
    """The `name:` of a task file after its --set overrides (its YAML only: nothing is built),
    else the file's stem when it cannot be read (the trial then reports why)."""
    from actsense.engine.spec.yamlio import apply_overrides, load_yaml

    key = (file, tuple(overrides), _file_state(file))
    if key not in _NAMES:
        try:
            loaded = load_yaml(file)
            name = apply_overrides(loaded.data, loaded.marks, list(overrides)).get("name")
        except ActsenseError:
            name = None
        _NAMES[key] = name if isinstance(name, str) and name else Path(file).stem
    return _NAMES[key]


def trial_key(row: dict) -> tuple[str, str, int]:
    return (row["file"], row["settings"], int(row["seed"]))


def selector_label(task) -> str:
    """The action-selection schemes of the task's subtasks, in order: 'sequential+random'."""
    names = []
    for sub in task.subtasks.values():
        cls = type(sub.selector).__name__.removesuffix("Selector")
        snake = "".join("_" + c.lower() if c.isupper() else c for c in cls).lstrip("_")
        if snake not in names:
            names.append(snake)
    return "+".join(names)


_LOADED: dict = {}  # (file, overrides, file state) -> the loaded task, in this process


def _file_state(path: str) -> tuple:
    try:
        st = Path(path).stat()
        return (st.st_mtime_ns, st.st_size)
    except OSError:
        return ()


def load_cached(file: str, overrides: list[str]):
    """The task of ``file`` with ``overrides``, loaded once per process (again when the file
    changes). Safe because a run never changes its task (tests/test_isolation.py)."""
    from actsense.engine.build.loader import load_task

    key = (file, tuple(overrides), _file_state(file))
    task = _LOADED.get(key)
    if task is None:
        task = load_task(file, overrides)[0]
        if len(_LOADED) >= 64:  # a long grid: keep the memory bounded
            _LOADED.clear()
        _LOADED[key] = task
    return task


def _backend_choice(text: str):
    """The trial's ``--backend`` (None: the task's own)."""
    if not text:
        return None
    from actsense.engine.backends.table import parse_backend

    return parse_backend(text)


def run_trial(trial: Trial) -> dict:
    """Run one trial -> its row (see results.COLUMNS). A trial that cannot run (bad override,
    unreachable backend, a bug) gives a row with ``error`` set instead of stopping the bench."""
    from actsense.engine.run.compose import make_run

    t0 = time.perf_counter()
    base = {
        "task": Path(trial.file).stem,
        "file": trial.file,
        "settings": trial.settings_json,
        "compute_slowdown": trial.compute_slowdown,
        "seed": int(trial.seed),
    }
    try:
        task = load_cached(trial.file, trial.overrides)
        base["task"] = task.name
        base["selector"] = selector_label(task)
        base["tolerance_m"] = task.spec.tolerance.radius
        base["at_least"] = task.spec.tolerance.at_least
        per_action: list[float] = []

        def on_action(run, rec):
            wall = rec.timing.wall  # wall seconds, not the run clock's
            per_action.append(wall.select_s + wall.update_s)

        log = None if trial.log_dir is None else Path(trial.log_dir) / f"{trial.name}.jsonl"
        run = make_run(
            task,
            trial.seed,
            backend_factory=_backend_choice(trial.backend),
            log_path=log,
            on_action=on_action,
            compute_slowdown=trial.compute_slowdown,
        )
        # BLAS sums split across threads round differently with the thread count (the belief's
        # weighted means are matrix products): one BLAS thread, here and on every worker, keeps
        # a trial's result the same bit for bit wherever it runs
        try:
            with threadpool_limits(limits=1, user_api="blas"):
                res = run.run().to_dict()
        finally:
            if run.log is not None:
                run.log.close()
        res["compute_per_action_s"] = per_action
    except SpecError as exc:
        return {**base, "error": "; ".join(d.format() for d in exc.diagnostics), "wall_s": time.perf_counter() - t0}
    except ActsenseError as exc:
        return {**base, "error": str(exc), "wall_s": time.perf_counter() - t0}
    except Exception as exc:  # noqa: BLE001 (a bug in one trial must not end a bench of hundreds: record it)
        return {**base, "error": f"internal error: {type(exc).__name__}: {exc}", "wall_s": time.perf_counter() - t0}
    from actsense.engine.experiments.results import row_from_result

    return row_from_result(base, res, wall_s=time.perf_counter() - t0)
