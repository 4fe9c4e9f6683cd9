"""`actsense serve` in a subprocess on a free loopback port, for the tests, the golden runs and the
benchmarks that run a task the way it meets a robot (through the link)."""

from __future__ import annotations

import contextlib
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path


@contextlib.contextmanager
def serving(args: list[str], cwd: str | Path) -> Iterator[tuple[str, subprocess.Popen]]:
    """Start ``actsense serve ARGS --listen 127.0.0.1:0`` -> (its host:port, the process), once the
    server says where to connect; stopped with SIGTERM on leaving (``returncode`` is then set).
    A server that exits before saying so raises RuntimeError."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "actsense.engine.cli.main", "serve", *args, "--listen", "127.0.0.1:0"],
        stderr=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        text=True,
        cwd=cwd,
    )
    try:
        address = None
        for line in proc.stderr:
            if "connect with --backend tcp://" in line:
                address = line.rsplit("tcp://", 1)[1].strip()
                break
        if address is None:
            raise RuntimeError("the server did not start")
        yield address, proc
    finally:
        proc.terminate()
        proc.wait(timeout=30)
        proc.stderr.close()
