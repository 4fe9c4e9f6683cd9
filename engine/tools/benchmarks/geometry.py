"""`actsense benchmark geometry`: the kernel against the naive trimesh / python-fcl path, then the
filter update and the entropy decision on the real primitives."""

from __future__ import annotations

import json
from pathlib import Path

from actsense.engine.tools.benchmarks.base import Benchmark, bundled, add_json_arguments, wants_json


def bundled_meshes() -> list[Path]:
    """The bundled meshes (tasks/meshes/*.stl, from the working directory or the checkout)."""
    folder = Path(bundled("tasks/meshes"))
    return sorted(folder.glob("*.stl")) if folder.is_dir() else []


def _sizes(text: str) -> tuple[int, ...]:
    import argparse

    try:
        sizes = tuple(int(s) for s in text.split(","))
    except ValueError:
        sizes = ()
    if not sizes or min(sizes) < 1:
        raise argparse.ArgumentTypeError(f"expected query counts like 1000,10000, got '{text}'")
    return sizes


def _arguments(p) -> None:
    p.add_argument("--mesh", action="append", help="an extra mesh file (repeatable)")
    p.add_argument("--only", nargs="+", metavar="NAME", help="these bundled meshes only (by name, e.g. feature_part)")
    p.add_argument(
        "--sizes", type=_sizes, default=(1000, 10000, 100000), help="query counts (default 1000,10000,100000)"
    )
    p.add_argument("--no-large", action="store_true", help="no generated 80k-face stand-in for a large mesh")
    p.add_argument("--no-pipeline", action="store_true", help="the kernel only (no filter update, no decision)")
    p.add_argument("--first-seed", type=int, default=0)
    add_json_arguments(p)


def _run(args) -> int:
    import numpy as np

    from actsense.engine.tools.benchmarks.kernel import format_geometry_table, run_geometry_benchmark
    from actsense.engine.tools.benchmarks.pipeline import format_pipeline_table, run_pipeline_benchmark

    meshes = bundled_meshes()
    if args.only:
        unknown = sorted(set(args.only) - {m.stem for m in meshes})
        if unknown:
            from actsense.engine.errors import ActsenseError

            names = ", ".join(m.stem for m in meshes)
            raise ActsenseError(f"--only: no bundled mesh named {', '.join(unknown)} (bundled: {names})")
        meshes = [m for m in meshes if m.stem in args.only]
    extra = [Path(p) for p in (args.mesh or [])]
    result = run_geometry_benchmark(
        meshes + extra, sizes=args.sizes, rng=np.random.default_rng(args.first_seed), ensure_large=not args.no_large
    )
    feature = next((m for m in meshes if m.stem == "feature_part"), None)
    pipeline = None
    if feature and not args.no_pipeline:
        pipeline = run_pipeline_benchmark(feature, np.random.default_rng(args.first_seed))
    if wants_json(args):
        print(json.dumps({"kernel": result, "pipeline": pipeline}, indent=2, default=float))
    else:
        print(format_geometry_table(result))
        if pipeline:
            print()
            print(format_pipeline_table(pipeline))
    return 0


BENCHMARK = Benchmark("geometry", "geometry kernel throughput against trimesh / python-fcl", _arguments, _run)
