"""`actsense benchmark geometry`: the kernel against the naive trimesh / python-fcl path, then the
filter update and the entropy decision on the real primitives."""

from __future__ import annotations

import json
from pathlib import Path

from actsense.engine.tools.benchmarks.base import Benchmark


def _arguments(p) -> None:
    p.add_argument("--mesh", action="append", help="an extra mesh file (repeatable)")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--json", action="store_true")


def _run(args) -> int:
    import numpy as np

    from actsense.engine.tools.benchmarks.kernel import format_geometry_table, run_geometry_benchmark

    from actsense.engine.tools.benchmarks.pipeline import format_pipeline_table, run_pipeline_benchmark

    here = Path(__file__).resolve().parent.parent
    folder = next((d for d in (Path("tasks/meshes"), here / "tasks" / "meshes") if d.is_dir()), None)
    meshes = sorted(folder.glob("*.stl")) if folder else []
    extra = [Path(p) for p in (args.mesh or [])]
    result = run_geometry_benchmark(meshes + extra, rng=np.random.default_rng(args.first_seed))
    feature = next((m for m in meshes if m.stem == "feature_part"), None)
    pipeline = run_pipeline_benchmark(feature, np.random.default_rng(args.first_seed)) if feature else None
    if args.json:
        print(json.dumps({"kernel": result, "pipeline": pipeline}, indent=2, default=float))
    else:
        print(format_geometry_table(result))
        if pipeline:
            print()
            print(format_pipeline_table(pipeline))
    return 0


BENCHMARK = Benchmark("geometry", "geometry kernel throughput against trimesh / python-fcl", _arguments, _run)
