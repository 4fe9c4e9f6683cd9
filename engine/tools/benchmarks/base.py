"""What a speed or accuracy benchmark declares: its name, help, arguments and how it runs."""

from __future__ import annotations

import argparse
import statistics
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

#: The checkout this package runs from (bundled tasks and meshes are found under it).
CHECKOUT = Path(__file__).resolve().parents[3]


def bundled(path: str) -> str:
    """A bundled file or folder named relative to the checkout (``tasks/table2/v_block.yaml``):
    as given when it exists from the working directory, else the checkout's."""
    return path if Path(path).exists() else str(CHECKOUT / path)


@dataclass(frozen=True)
class Benchmark:
    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


def median_seconds(fn: Callable[[], object], repeats: int) -> float:
    """The median wall time of ``repeats`` calls of fn(), s."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def positive_int(text: str) -> int:
    """An argparse type: an integer of at least 1 (else argparse's one-line error)."""
    n = int(text)
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {n}")
    return n


def add_json_arguments(p: argparse.ArgumentParser) -> None:
    """``--json`` (one JSON object on stdout instead of the text report) and its alias
    ``--format json``, as the other commands spell them."""
    p.add_argument("--json", action="store_true", help="print one JSON object instead of the text report")
    p.add_argument("--format", choices=["text", "json"], default="text", help="text, or json (the same as --json)")


def wants_json(args: argparse.Namespace) -> bool:
    """True when ``--json`` or ``--format json`` was given."""
    return bool(getattr(args, "json", False) or getattr(args, "format", "text") == "json")
