"""`actsense benchmark NAME`: speed and accuracy benchmarks that print figures.

Each benchmark registers here with its own arguments; `actsense benchmark --help` lists them.
Speed targets are checked by these commands, never by timed unit tests.
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from typing import Callable


@dataclass(frozen=True)
class Benchmark:
    name: str
    help: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    run: Callable[[argparse.Namespace], int]


BENCHMARKS: dict[str, Benchmark] = {}


def register(bench: Benchmark) -> Benchmark:
    if bench.name in BENCHMARKS:
        raise ValueError(f"benchmark '{bench.name}' registered twice")
    BENCHMARKS[bench.name] = bench
    return bench


def add_parser(sub) -> None:
    """The `benchmark` subcommand with one sub-subcommand per registered benchmark."""
    _load_builtin()
    p = sub.add_parser("benchmark", help="speed/accuracy benchmarks that print figures (geometry, ...)")
    names = p.add_subparsers(dest="benchmark", required=True, metavar="NAME")
    for b in BENCHMARKS.values():
        sp = names.add_parser(b.name, help=b.help)
        b.add_arguments(sp)
        sp.set_defaults(func=b.run)


def _load_builtin() -> None:
    """Import the modules that register the built-in benchmarks (each registers once)."""
    from . import bench_clock, bench_geometry, bench_meshes  # noqa: F401
    from . import bench_validate  # noqa: F401
    from . import bench_physics  # noqa: F401
    from .link import bench_link  # noqa: F401
    from .experiments import scaling  # noqa: F401
