"""`actsense bench`: seeded trials of task graphs, in parallel on Dask, swept over a grid,
saved one row per trial (Parquet/CSV) with the summary as JSON, resumable."""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

from actsense.engine.experiments.deps import available
from actsense.engine.experiments.progress import Progress
from actsense.engine.experiments.results import PartialWriter, dedupe, group, read_results, write_results
from actsense.engine.experiments.plan import plan
from actsense.engine.experiments.trials import trial_key

EXIT_OK, EXIT_ERRORS, EXIT_INTERRUPTED = 0, 1, 130


def add_arguments(b) -> None:
    """The bench options (the parser itself, its tasks and --set live in cli.py)."""
    b.add_argument("--seeds", type=int, default=20, help="trials per task and setting (default 20)")
    b.add_argument("--first-seed", type=int, default=0)
    b.add_argument("--json", action="store_true", help="print the summary as JSON")
    b.add_argument("--log-dir", default="runs/bench", help="where run logs go (default runs/bench)")
    b.add_argument(
        "--compute-slowdown",
        default=None,
        metavar="F[,F...]",
        help="scale compute time on the simulated clock; several values are a grid axis (default 1)",
    )
    b.add_argument(
        "--grid",
        action="append",
        default=[],
        metavar="PATH=V1,V2,...",
        help="a sweep axis: run every value (repeatable: the Cartesian product), e.g. "
        "subtasks.S.particles=5000,20000 or compute_slowdown=1,4",
    )
    b.add_argument(
        "--workers",
        type=int,
        default=None,
        help="trials at once on this machine: this process and N-1 worker processes of a Dask LocalCluster (default: one per core; 1 = serial in this process)",
    )
    b.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        help="run on an existing Dask scheduler (dask-jobqueue, dask-kubernetes, `dask scheduler`)",
    )
    b.add_argument("--dashboard", metavar="ADDR", help="serve the Dask dashboard at ADDR, e.g. :8787 (default: none)")
    b.add_argument("--retries", type=int, default=2, help="times a trial is rerun when its worker dies (default 2)")
    b.add_argument(
        "--results",
        metavar="FILE",
        help="one row per trial: .parquet or .csv (default <log-dir>/results-<time>.parquet, .csv without pyarrow); "
        "the summary goes to FILE.summary.json",
    )
    b.add_argument(
        "--resume", metavar="RESULTS", help="skip the trials already in RESULTS (and add the new rows to it)"
    )
    b.add_argument("--quiet", action="store_true", help="no progress")


def _summary_path(results: Path) -> Path:
    return results.with_name(results.stem + ".summary.json")


def _default_results(log_dir: Path) -> Path:
    ext = ".parquet" if available("pyarrow") else ".csv"
    return log_dir / f"results-{time.strftime('%Y%m%d-%H%M%S')}{ext}"


def cmd_bench(args) -> int:
    from actsense.engine.experiments.summary import format_table, summarize
    from actsense.engine.experiments import executor

    trials = plan(args)
    results = Path(args.results or args.resume or _default_results(Path(args.log_dir)))
    previous = dedupe(read_results(args.resume)) if args.resume else []
    done = {trial_key(r) for r in previous if not r.get("error")}
    todo = [t for t in trials if t.key not in done]
    order = {t.key: t.index for t in trials}
    rows: list[dict] = []
    progress = Progress(enabled=not args.quiet)
    partial = PartialWriter(results)
    where = executor.describe(args.workers, args.scheduler) if todo else "nothing to run"

    def on_row(row: dict) -> None:
        partial.write(row)
        rows.append(row)
        progress.update(row)

    interrupted = False
    progress.start(len(todo), skipped=len(trials) - len(todo))
    try:
        if todo:
            executor.run(
                todo,
                on_row,
                workers=args.workers,
                scheduler=args.scheduler,
                dashboard=args.dashboard,
                retries=args.retries,
            )
    except KeyboardInterrupt:
        interrupted = True
    finally:
        progress.close()
        final = dedupe(previous + rows)
        final.sort(key=lambda r: (order.get(trial_key(r), len(order)), r["file"], r["settings"], r["seed"]))
        write_results(results, final)
        partial.close(remove=True)
    summaries = [summarize(g) for g in group(final)]
    slowdowns = sorted({t.compute_slowdown for t in trials})
    payload = {
        "seeds": list(range(args.first_seed, args.first_seed + args.seeds)),
        "grid": args.grid,
        "compute_slowdown": slowdowns[0] if len(slowdowns) == 1 else slowdowns,
        "ran_on": where,
        "results": str(results),
        "trials": len(final),
        "tasks": summaries,
    }
    _summary_path(results).write_text(json.dumps(payload, indent=2), encoding="utf-8")
    if args.json:
        print(json.dumps(payload, indent=2))
    else:
        print(format_table(summaries))
        print(
            f"{len(rows)} trials run ({where}); results: {results}, summary: {_summary_path(results)}", file=sys.stderr
        )
    if interrupted and len(rows) < len(todo):
        print(
            f"actsense: interrupted: {len(rows)} of {len(todo)} trials finished and saved; "
            f"finish with --resume {results}",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    ok = all(s["localized"] == s["trials"] and not s["errors"] for s in summaries)
    return EXIT_OK if ok else EXIT_ERRORS


__all__ = ["add_arguments", "cmd_bench"]
