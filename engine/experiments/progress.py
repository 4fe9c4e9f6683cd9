"""Progress of a bench: a live bar (rich) with done, failures and ETA on a terminal; one plain
line per finished trial off one (a log file, CI)."""

from __future__ import annotations

import json
import sys
import time

from actsense.engine.experiments.deps import available


def describe(row: dict) -> str:
    """One finished trial in a few words."""
    if row.get("error"):
        return f"{row['task']} seed {row['seed']}: ERROR {row['error']}"
    err = row.get("target_error_m")
    mark = "ok  " if row["localized"] else "FAIL"
    err_txt = "-" if err is None else f"{err * 1000:.2f} mm"
    try:
        settings = json.loads(row.get("settings") or "{}")
    except json.JSONDecodeError:
        settings = {}
    shown = {k: v for k, v in settings.items() if not (k == "compute_slowdown" and float(v) == 1.0)}
    extra = f" [{', '.join(f'{k}={v}' for k, v in shown.items())}]" if shown else ""
    return (
        f"{row['task']}{extra} seed {row['seed']}: {mark} {row['actions']} actions, error {err_txt}, "
        f"{row['total_s']:.1f} s"
    )


def _eta(seconds: float | None) -> str:
    if seconds is None:
        return "?"
    m, s = divmod(int(seconds + 0.5), 60)
    h, m = divmod(m, 60)
    return f"{h}h{m:02d}m" if h else f"{m}m{s:02d}s"


class Progress:
    """``start(total)``, ``update(row)`` per finished trial, ``close()``."""

    def __init__(self, enabled: bool = True, stream=None, live: bool | None = None) -> None:
        self.enabled = enabled
        self.stream = stream or sys.stderr
        tty = getattr(self.stream, "isatty", lambda: False)()
        self.live = (tty if live is None else live) and available("rich")
        self.done = self.failures = self.errors = 0
        self.total = 0
        self._bar = None

    def start(self, total: int, skipped: int = 0) -> None:
        self.total, self.t0 = total, time.monotonic()
        if not self.enabled:
            return
        if skipped:
            print(f"resume: {skipped} trials already in the results, {total} to run", file=self.stream, flush=True)
        if self.live:
            from rich.console import Console
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )
            from rich.progress import Progress as Bar

            self._bar = Bar(
                TextColumn("bench"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("failures {task.fields[failures]}"),
                TextColumn("elapsed"),
                TimeElapsedColumn(),
                TextColumn("eta"),
                TimeRemainingColumn(),
                console=Console(file=self.stream),
                transient=False,
            )
            self._bar.start()
            self._task = self._bar.add_task("bench", total=total, failures=0)

    def update(self, row: dict) -> None:
        self.done += 1
        self.errors += bool(row.get("error"))
        self.failures += bool(row.get("error")) or not row.get("localized")
        if not self.enabled:
            return
        if self._bar is not None:
            self._bar.update(self._task, advance=1, failures=self.failures)
            if row.get("error"):
                self._bar.console.print(describe(row))
            return
        elapsed = time.monotonic() - self.t0
        eta = elapsed / self.done * (self.total - self.done) if self.done else None
        print(
            f"[{self.done}/{self.total}] {describe(row)}  (failures {self.failures}, eta {_eta(eta)})",
            file=self.stream,
            flush=True,
        )

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None
