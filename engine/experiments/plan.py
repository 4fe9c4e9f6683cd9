"""A bench's trials: every task file at every grid point, for every seed, in order."""

from __future__ import annotations

import sys
from pathlib import Path

from actsense.engine.errors import ConfigError
from actsense.engine.experiments.grid import expand, overrides_of
from actsense.engine.experiments.trials import Trial


def plan(args) -> list[Trial]:
    """The bench's trials (``args``: `actsense bench`'s options), in order: task file, grid point, seed. Every task is loaded once at
    every grid point first, so a bad file or override stops the bench before anything runs."""
    from actsense.engine.build.loader import load_task

    if args.seeds < 1:
        raise ConfigError(f"--seeds {args.seeds}: at least 1")
    seeds = range(args.first_seed, args.first_seed + args.seeds)
    points = expand(args.grid, args.compute_slowdown)
    log_dir = str(Path(args.log_dir).resolve()) if args.log_dir else None
    backend = getattr(args, "backend", None) or ""
    trials = []
    for path in args.tasks:
        file = str(Path(path).resolve())
        for i, point in enumerate(points):
            _, warnings = load_task(file, list(args.set) + overrides_of(point))
            if i == 0:
                for w in warnings:
                    print(w.format(), file=sys.stderr)
            for seed in seeds:
                trials.append(
                    Trial(
                        file=file,
                        seed=seed,
                        settings=tuple(point.items()),
                        base_overrides=tuple(args.set),
                        log_dir=log_dir,
                        backend=backend,
                        index=len(trials),
                    )
                )
    return trials
