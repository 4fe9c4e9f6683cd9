"""Dask worker preload for LocalCluster workers: leave Ctrl-C to the bench.

A terminal's Ctrl-C reaches every process of its foreground group, the worker processes too; the
bench (the client) handles it by cancelling the trials and closing the cluster, so a worker
ignores SIGINT instead of dying with a traceback of its own.
"""

from __future__ import annotations

import signal


def dask_setup(worker) -> None:  # called by distributed in the worker process, on its main thread
    try:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    except ValueError:  # not the main thread (a threaded worker): nothing to do
        pass
