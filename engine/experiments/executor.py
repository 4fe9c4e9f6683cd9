"""Where trials run: in this process (``workers=1``), on this machine's cores (``workers=N``:
this process and a Dask LocalCluster of N - 1 worker processes, ``run_local``), or on an
existing Dask scheduler (``tcp://HOST:PORT``: dask-jobqueue on Slurm, dask-kubernetes, a
`dask scheduler` started by hand).

Each finished row goes to ``on_row`` at once (the caller saves it). A worker that dies loses
only the trial it was running: the scheduler gives it to another worker, up to ``retries``
times, after which the trial is a row with an error. Ctrl-C cancels what is left, closes the
cluster and raises KeyboardInterrupt; the rows already delivered are the caller's to keep.
"""

from __future__ import annotations

import contextlib
import logging
import os
import queue
import threading
import uuid
from collections import deque
from collections.abc import Callable, Iterable
from pathlib import Path

from actsense.engine.errors import ConfigError
from actsense.engine.experiments.deps import require
from actsense.engine.experiments.trials import Trial, run_trial


def default_workers() -> int:
    """One worker per core this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def run_serial(trials: Iterable[Trial], on_row: Callable[[dict], None]) -> None:
    for t in trials:
        on_row(run_trial(t))


@contextlib.contextmanager
def _quiet_dask():
    """Dask's own chatter (startup banners, 'restarting worker', shutdown noise) at ERROR only."""
    names = (
        "distributed",
        "distributed.scheduler",
        "distributed.nanny",
        "distributed.worker",
        "distributed.core",
        "distributed.comm",
        "distributed.client",
        "tornado",
        "asyncio",
    )
    saved = {n: logging.getLogger(n).level for n in names}
    for n in names:
        logging.getLogger(n).setLevel(logging.CRITICAL if n in ("tornado", "asyncio") else logging.ERROR)
    try:
        yield
    finally:
        for n, level in saved.items():
            logging.getLogger(n).setLevel(level)


@contextlib.contextmanager
def dask_client(
    workers: int | None = None,
    scheduler: str | None = None,
    dashboard: str | None = None,
    retries: int = 2,
    connect_timeout: float = 15.0,
):
    """A ``distributed.Client``: on ``scheduler`` if given, else on a new LocalCluster of
    ``workers`` single-threaded worker processes (no dashboard unless ``dashboard`` is an address)."""
    dask = require("dask", "a parallel bench (--workers N > 1 or --scheduler)")
    distributed = require("distributed", "a parallel bench (--workers N > 1 or --scheduler)")
    # distributed writes its worker thread limits (OMP_NUM_THREADS=1, ...) into this process's
    # environment to spawn workers; put it back, or every later subprocess of this process
    # (a fresh run, a test) would inherit them
    saved_env = dict(os.environ)
    settings = {
        "distributed.scheduler.allowed-failures": retries,
        "distributed.worker.daemon": False,
        # distributed sets MALLOC_TRIM_THRESHOLD_ in its workers' environment by default; setting
        # any glibc malloc tunable turns off glibc's dynamic mmap threshold, so every numpy
        # temporary above 128 KiB (a 20,000-particle array) would be mmap'ed and unmapped again,
        # and the page faults would slow a worker's trial well below this process's (figures:
        # docs/experiments.md). None unsets it (distributed.nanny._get_env_variables).
        "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
        # the statistical profiler (a stack sample every 10 ms) and the GIL monitor (a poll every
        # 1 ms) take the GIL from the trial's thread and slow its trial; a bench has no dashboard
        # to show them on.
        "distributed.worker.profile.enabled": False,
        "distributed.admin.system-monitor.gil.enabled": False,
        "distributed.admin.system-monitor.interval": "5s",
        # the event loop's health check ("tick", every 20 ms by default) wakes every process's
        # loop thread 50 times a second, each time taking the GIL from the trial's thread (and
        # the scheduler's loop shares the cores); it only times how long the loop was blocked,
        # for a warning, so once a second is enough (the bench's gain: docs/experiments.md).
        "distributed.admin.tick.interval": "1s",
        "distributed.admin.system-monitor.disk": False,  # dashboard-only counters
        "distributed.admin.system-monitor.host-cpu": False,
        "distributed.worker.memory.monitor-interval": "1s",
        "distributed.scheduler.work-stealing": False,  # trials wait in the scheduler's queue
        # workers forked from a server that has imported the engine once (worker_preload)
        "distributed.worker.multiprocessing-method": "forkserver",
    }
    with _quiet_dask(), dask.config.set(settings):
        cluster = None
        try:
            if scheduler:
                try:
                    client = distributed.Client(scheduler, timeout=f"{connect_timeout}s")
                except (OSError, TimeoutError) as exc:
                    raise ConfigError(f"--scheduler {scheduler}: cannot reach a Dask scheduler there ({exc})") from None
            else:
                # without a dashboard the scheduler still serves its health/metrics routes: on an
                # ephemeral loopback port, never on 8787
                sched = {} if dashboard else {"dashboard": False, "dashboard_address": "127.0.0.1:0"}
                _forkserver_preload(distributed)
                cluster = distributed.LocalCluster(
                    n_workers=workers or default_workers(),
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=dashboard,
                    scheduler_kwargs=sched,
                    silence_logs=logging.ERROR,
                    # one trial per core: the geometry kernel's threads would only oversubscribe it
                    env={"NUMBA_NUM_THREADS": "1"},
                    preload=["actsense.engine.experiments.worker_setup"],  # Ctrl-C is the bench's to handle
                )
                os.environ.clear()  # the workers are spawned: back to this process's own environment
                os.environ.update(saved_env)
                client = distributed.Client(cluster)
            try:
                yield client
            finally:
                with contextlib.suppress(Exception):
                    client.close(timeout=10)
        finally:
            if cluster is not None:
                with contextlib.suppress(Exception):
                    cluster.close(timeout=10)
            os.environ.clear()
            os.environ.update(saved_env)


def _forkserver_preload(distributed) -> None:
    """The forkserver the workers come from imports distributed's packages and the engine
    (``worker_preload``) before it forks them; it reads the environment once, when it starts,
    so the worker thread limits go in here too (NUMBA_NUM_THREADS: the compiled loops' threads)."""
    os.environ["NUMBA_NUM_THREADS"] = "1"  # this process's environment is restored by the caller
    ctx = distributed.utils.get_mp_context()  # sets distributed's own preload list on its first call
    if ctx.get_start_method() == "forkserver":  # ours replaces it: the engine's imports cover numpy & co.
        ctx.set_forkserver_preload(["distributed", "actsense.engine.experiments.worker_preload"])


def run_dask(
    trials: list[Trial],
    on_row: Callable[[dict], None],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    dashboard: str | None = None,
    retries: int = 2,
    client=None,
    function: Callable = run_trial,
    connect_timeout: float = 15.0,
) -> None:
    """Run ``trials`` on Dask; ``on_row(row)`` as each finishes (in the order they finish).
    ``client``: an open distributed.Client to use instead of a new cluster; ``function(trial) ->
    row`` is ``run_trial`` (another one only in tests)."""
    distributed = require("distributed", "a parallel bench (--workers N > 1 or --scheduler)")
    if client is not None:
        _submit_all(distributed, client, trials, on_row, retries, function)
        return
    with dask_client(workers, scheduler, dashboard, retries, connect_timeout) as own:
        _submit_all(distributed, own, trials, on_row, retries, function)


def _submit_all(distributed, client, trials, on_row, retries, function) -> None:
    """Submit every trial, hand each row on as it finishes; Ctrl-C cancels the rest."""
    bench_id = uuid.uuid4().hex[:8]
    by_key = {}
    futures = []
    for t in trials:
        fut = client.submit(function, t, key=f"actsense-{bench_id}-{t.index}-{t.name}", pure=False)
        by_key[fut.key] = t
        futures.append(fut)
    try:
        for fut in distributed.as_completed(futures):
            on_row(_row_of(distributed, fut, by_key[fut.key], retries))
    except KeyboardInterrupt:
        with contextlib.suppress(Exception):
            client.cancel(futures, force=True)
        raise


def _row_of(distributed, fut, trial: Trial, retries: int) -> dict:
    """The row of a finished future (an error row when its worker died or it failed outside
    run_trial); the future is released."""
    try:
        row = fut.result()
    except distributed.KilledWorker:
        row = _error_row(trial, f"the worker running this trial died {retries + 1} times")
    except Exception as exc:  # noqa: BLE001 (a worker-side failure outside run_trial)
        row = _error_row(trial, f"{type(exc).__name__}: {exc}")
    fut.release()
    return row


# ------------------------------------------------------------ this process and a LocalCluster


class _Feeder:
    """The trials of a ``run_local`` bench, shared by this process and the cluster's workers.

    ``pending`` is the one queue both take from. The cluster's thread starts the cluster and
    keeps ``depth`` trials per worker process submitted (a worker holds its next trial while it
    runs one, so it never waits for this busy process's scheduler); each finished future tops
    the workers up again from a callback thread. Rows reach ``on_row`` on the main thread only.
    """

    def __init__(self, distributed, trials, function, processes: int, retries: int, depth: int = 2) -> None:
        self.distributed, self.function, self.retries = distributed, function, retries
        self.processes, self.depth = processes, depth
        self.pending = deque(trials)
        self.lock = threading.Lock()
        self.inflight: dict = {}  # future key -> (trial, future), in submission order
        self.finished: queue.Queue = queue.Queue()  # (trial, future) done; None: the cluster is gone
        self.client = None
        self.stop = False
        self.closed = threading.Event()
        self.error: BaseException | None = None
        self.bench_id = uuid.uuid4().hex[:8]

    # the cluster's thread
    def serve(self, dashboard, connect_timeout) -> None:
        try:
            with dask_client(self.processes, None, dashboard, self.retries, connect_timeout) as client:
                with self.lock:
                    self.client = client
                self._top_up()
                self.closed.wait()
        except BaseException as exc:  # noqa: BLE001 (no cluster: this process runs what is left)
            self.error = exc
        finally:
            with self.lock:  # trials the cluster took and never finished go back to the queue
                for trial, _ in reversed(list(self.inflight.values())):
                    self.pending.appendleft(trial)
                self.inflight.clear()
                self.client = None
            self.finished.put(None)

    def _top_up(self) -> None:
        with self.lock:
            while self.client is not None and not self.stop and self.pending:
                if len(self.inflight) >= self.depth * self.processes:
                    break
                trial = self.pending.popleft()
                key = f"actsense-{self.bench_id}-{trial.index}-{trial.name}"
                fut = self.client.submit(self.function, trial, key=key, pure=False)
                self.inflight[fut.key] = (trial, fut)
                fut.add_done_callback(self._done)

    def _done(self, fut) -> None:  # Dask's callback thread
        with self.lock:
            entry = self.inflight.pop(fut.key, None)
        if entry is not None:  # else taken back by this process (cancelled) or the bench is stopping
            self.finished.put(entry)
        self._top_up()

    # the main thread
    def take(self) -> Trial | None:
        """The next trial for this process: from the queue; when it is empty, one still waiting
        behind another on a worker (cancelled there), so the bench does not end waiting on it."""
        with self.lock:
            if self.pending:
                return self.pending.popleft()
            if len(self.inflight) <= self.processes or self.client is None:
                return None
            key, (trial, fut) = next(reversed(self.inflight.items()))  # the last submitted
            del self.inflight[key]
            self.client.cancel([fut], force=True)
            return trial

    def deliver(self, on_row, block: bool) -> None:
        """Rows of the futures finished so far (waits for one when ``block``)."""
        while True:
            try:
                entry = self.finished.get(timeout=0.2) if block else self.finished.get_nowait()
            except queue.Empty:
                if block and self.busy():
                    continue
                return
            block = False
            if entry is not None:  # None: the cluster is gone
                trial, fut = entry
                on_row(_row_of(self.distributed, fut, trial, self.retries))

    def busy(self) -> bool:
        """Trials still on the workers."""
        with self.lock:
            return bool(self.inflight)

    def cancel(self) -> None:
        with self.lock:
            self.stop = True
            futures = [f for _, f in self.inflight.values()]
            self.inflight.clear()
            client = self.client
        if client is not None and futures:
            with contextlib.suppress(Exception):
                client.cancel(futures, force=True)


def run_local(
    trials: list[Trial],
    on_row: Callable[[dict], None],
    *,
    workers: int,
    dashboard: str | None = None,
    retries: int = 2,
    function: Callable | None = None,
    connect_timeout: float = 15.0,
) -> None:
    """Run ``trials`` on ``workers`` executors of this machine: this process and a LocalCluster
    of ``workers - 1`` worker processes. This process starts on the trials at once, on one
    numba thread, while the cluster starts beside it (its start-up then holds one core of
    the bench instead of both), and takes back a trial still queued on a worker when
    nothing else is left; the workers are fed from the same queue. A trial's row is the same
    whoever runs it (tests/test_experiments.py). If the cluster cannot start, this process runs
    every trial. Ctrl-C cancels what is left, closes the cluster and raises KeyboardInterrupt."""
    from actsense.primitives.geometry import compiled

    distributed = require("distributed", "a parallel bench (--workers N > 1 or --scheduler)")
    function = function or run_trial
    feeder = _Feeder(distributed, trials, function, max(1, workers - 1), retries)
    compiled.enabled()  # numba imported here, before the cluster's thread edits the environment
    thread = threading.Thread(
        target=feeder.serve, args=(dashboard, connect_timeout), name="actsense-cluster", daemon=True
    )
    with _quiet_dask():
        thread.start()
        try:
            with compiled.threads(1):
                while True:
                    feeder.deliver(on_row, block=False)
                    trial = feeder.take()
                    if trial is not None:
                        on_row(function(trial))
                    elif feeder.busy():
                        feeder.deliver(on_row, block=True)
                    else:
                        break
        except BaseException:
            feeder.cancel()
            with contextlib.suppress(BaseException):  # the workers' finished rows are kept too
                feeder.deliver(on_row, block=False)
            raise
        finally:
            feeder.closed.set()
            thread.join(timeout=60)  # dask_client puts this process's environment back
    if feeder.error is not None:
        import sys

        print(
            f"actsense: the Dask cluster did not start or went away ({type(feeder.error).__name__}: "
            f"{feeder.error}); this process ran the trials it left",
            file=sys.stderr,
        )
    if feeder.pending:  # the cluster went away with trials taken back: run them here
        with compiled.threads(1):
            while feeder.pending:
                on_row(function(feeder.pending.popleft()))


def _error_row(trial: Trial, message: str) -> dict:
    return {
        "task": Path(trial.file).stem,
        "file": trial.file,
        "settings": trial.settings_json,
        "compute_slowdown": trial.compute_slowdown,
        "seed": int(trial.seed),
        "error": message,
    }


def describe(workers: int | None = None, scheduler: str | None = None) -> str:
    """Where ``run`` will run the trials, in words."""
    from actsense.engine.experiments.deps import available

    n = workers or default_workers()
    if scheduler:
        return f"Dask scheduler {scheduler}"
    if n <= 1 or (workers is None and not available("distributed")):
        return "serial (in process)"
    return f"this process + a Dask LocalCluster of {n - 1} worker{'s' if n > 2 else ''}"


def run(
    trials: list[Trial],
    on_row: Callable[[dict], None],
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    dashboard: str | None = None,
    retries: int = 2,
    connect_timeout: float = 15.0,
) -> str:
    """Run ``trials`` where asked -> a word saying where ('serial', 'local cluster of N', address).
    With no ``workers`` given and no Dask installed, the trials run serially (with a note)."""
    from actsense.engine.experiments.deps import available

    n = workers or default_workers()
    if workers is None and scheduler is None and n > 1 and not available("distributed"):
        import sys

        print(
            "actsense: dask is not installed: running the trials one after another "
            "(pip install 'actsense[dask]' to run them in parallel)",
            file=sys.stderr,
        )
        n = 1
    if scheduler is None and n <= 1:
        run_serial(trials, on_row)
        return "serial (in process)"
    if scheduler is None:
        run_local(trials, on_row, workers=n, dashboard=dashboard, retries=retries, connect_timeout=connect_timeout)
        return describe(n)
    run_dask(
        trials,
        on_row,
        workers=n,
        scheduler=scheduler,
        dashboard=dashboard,
        retries=retries,
        connect_timeout=connect_timeout,
    )
    return f"Dask scheduler {scheduler}"
