"""`actsense benchmark NAME`: speed and accuracy benchmarks that print figures.

Each module named in ``MODULES`` declares one ``BENCHMARK`` (``base.Benchmark``) with its own
arguments; `actsense benchmark --help` lists them. The modules are imported only when the
`benchmark` command builds its options. Speed targets are checked by these commands, never by
timed unit tests.
"""

from __future__ import annotations

import importlib

from actsense.engine.tools.benchmarks.base import Benchmark

#: the built-in benchmarks, in the order `actsense benchmark --help` lists them
MODULES = ("clock", "geometry", "update_profile", "pace", "meshes", "validate", "physics", "link", "scaling", "runs")


def benchmarks() -> dict[str, Benchmark]:
    """name -> Benchmark of every built-in benchmark (imports their modules)."""
    out: dict[str, Benchmark] = {}
    for module in MODULES:
        bench = importlib.import_module(f"actsense.engine.tools.benchmarks.{module}").BENCHMARK
        if bench.name in out:
            raise ValueError(f"benchmark '{bench.name}' declared twice")
        out[bench.name] = bench
    return out


def add_parser(sub) -> None:
    """The `benchmark` subcommand with one sub-subcommand per benchmark."""
    p = sub.add_parser("benchmark", help="speed/accuracy benchmarks that print figures (geometry, ...)")
    names = p.add_subparsers(dest="benchmark", required=True, metavar="NAME")
    for b in benchmarks().values():
        sp = names.add_parser(b.name, help=b.help)
        b.add_arguments(sp)
        sp.set_defaults(func=b.run)
