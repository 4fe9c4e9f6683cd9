"""`actsense benchmark runs`: the wall time of `actsense run` per task and seed, each run a fresh
process with warm caches, as a user meets it; with ``--against REV``, the same runs of another
commit of this checkout alternated with this tree's, on the same seeds, with the paired mean
difference, its 95 % interval, and whether every run's summary (the estimate, the error, the
path) stayed the same in the lines both commits print (a line only one prints, such as one
added to the summary since, is named, not counted as a change).

This tree's runs use the caches a user's runs use (``ACTSENSE_CACHE_DIR``, ``NUMBA_CACHE_DIR``);
the other commit is checked out into a temporary git worktree and imported from there (a folder
holding an ``actsense`` link to it comes first on ``PYTHONPATH``), with caches of its own. One
untimed run of each task per side first fills what is missing (the kernels, each mesh's
geometry), so every timed run starts warm.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from actsense.engine.tools.benchmarks.base import (
    CHECKOUT,
    Benchmark,
    add_json_arguments,
    bundled,
    positive_int,
    wants_json,
)


def _arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("tasks", nargs="*", help="task files (default tasks/examples/tilted_6dof_flat.yaml)")
    p.add_argument("--seeds", type=positive_int, default=6, help="seeds per task (default 6)")
    p.add_argument("--first-seed", type=int, default=0)
    p.add_argument("--set", action="append", default=[], metavar="PATH=VALUE", help="passed to every run")
    p.add_argument(
        "--against",
        metavar="REV",
        help="a commit of this checkout to time on the same runs, alternated with this tree",
    )
    add_json_arguments(p)


@dataclass
class Side:
    """Where one side's runs import actsense from, and its own caches."""

    name: str
    cwd: Path
    env: dict


def _side(name: str, cwd: Path, pythonpath: Path | None = None, cache: Path | None = None) -> Side:
    env = dict(os.environ)
    if cache is not None:
        env["ACTSENSE_CACHE_DIR"] = str(cache)
        env["NUMBA_CACHE_DIR"] = str(cache / "numba")
    if pythonpath is not None:
        env["PYTHONPATH"] = os.pathsep.join([str(pythonpath), *filter(None, [env.get("PYTHONPATH")])])
    return Side(name, cwd, env)


def _worktree(rev: str, scratch: Path) -> tuple[Path, Path]:
    """A detached worktree of ``rev`` and a folder whose ``actsense`` links to it; ValueError
    naming the revision when git cannot make it."""
    tree = scratch / "tree"
    out = subprocess.run(
        ["git", "-C", str(CHECKOUT), "worktree", "add", "--detach", str(tree), rev],
        capture_output=True,
        text=True,
    )
    if out.returncode != 0:
        last = (out.stderr.strip().splitlines() or ["git failed"])[-1]
        raise ValueError(f"cannot check out {rev!r} of {CHECKOUT}: {last}")
    pkg = scratch / "pkg"
    pkg.mkdir()
    (pkg / "actsense").symlink_to(tree, target_is_directory=True)
    return tree, pkg


def _remove_worktree(tree: Path) -> None:
    subprocess.run(["git", "-C", str(CHECKOUT), "worktree", "remove", "--force", str(tree)], capture_output=True)


def _run(side: Side, task: str, seed: int, sets: list[str], log: Path) -> tuple[float, str]:
    """One `actsense run` in a fresh process -> (wall seconds, the summary without its log line);
    RuntimeError when the run neither localized nor ended unlocalized (exit 0 or 1)."""
    cmd = [sys.executable, "-m", "actsense.engine.cli.main", "run", task, "--seed", str(seed), "--quiet"]
    cmd += ["--log", str(log)] + [a for s in sets for a in ("--set", s)]
    t0 = time.perf_counter()
    out = subprocess.run(cmd, cwd=side.cwd, env=side.env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if out.returncode not in (0, 1):
        last = (out.stderr.strip().splitlines() or [f"exit status {out.returncode}"])[-1]
        raise RuntimeError(f"{side.name}: run of {task} seed {seed} failed: {last}")
    summary = "\n".join(line for line in out.stdout.splitlines() if not line.strip().startswith("log "))
    return wall, summary


def measure(tasks: list[str], seeds: list[int], sets: list[str], against: str | None) -> dict:
    """Every (task, seed) run once per side, the order alternating pair by pair."""
    scratch = Path(tempfile.mkdtemp(prefix="actsense-runs-"))
    tree = None
    try:
        sides = [_side("this tree", CHECKOUT)]
        if against is not None:
            tree, pkg = _worktree(against, scratch)
            sides.append(_side(against, tree, pkg, scratch / "cache"))
        log = scratch / "run.jsonl"
        for side in sides:  # compile and build into each side's caches, untimed: every task's meshes
            for task in tasks:
                _run(side, task, seeds[0], sets, log)
        rows = []
        for i, (task, seed) in enumerate((t, s) for t in tasks for s in seeds):
            order = sides if i % 2 == 0 else sides[::-1]
            got = {side.name: _run(side, task, seed, sets, log) for side in order}
            row = {"task": task, "seed": seed, "load": os.getloadavg()[0]}
            row["wall_s"] = {name: wall for name, (wall, _) in got.items()}
            row["same_summary"], row["only"] = compare_summaries({name: text for name, (_, text) in got.items()})
            rows.append(row)
        return {"sides": [s.name for s in sides], "runs": rows, "by_task": _by_task(rows, sides)}
    finally:
        if tree is not None:
            _remove_worktree(tree)
        shutil.rmtree(scratch, ignore_errors=True)


def _summary_lines(text: str) -> dict[str, list[str]]:
    """A run's summary as {label: its lines}: a line's label is what comes before its first run
    of two spaces ("target error", "refined"), "" for the headline."""
    out: dict[str, list[str]] = {}
    for line in text.splitlines():
        body = line.strip()
        if body:
            label = body.split("  ", 1)[0] if "  " in body else ""
            out.setdefault(label, []).append(body)
    return out


def compare_summaries(summaries: dict[str, str]) -> tuple[bool, dict[str, list[str]]]:
    """Whether every side's summary says the same in the lines they all print, and the labels
    of the lines only some sides print, by side (a line added to the summary since the other
    commit, such as "refined", is no change of the run)."""
    parsed = {name: _summary_lines(text) for name, text in summaries.items()}
    common = set.intersection(*(set(p) for p in parsed.values())) if parsed else set()
    same = all(len({tuple(p[label]) for p in parsed.values()}) == 1 for label in common)
    only = {name: sorted(set(p) - common) for name, p in parsed.items() if set(p) - common}
    return same, only


def _by_task(rows: list[dict], sides: list[Side]) -> dict:
    from actsense.engine.experiments.stats import mean_ci  # scipy: only once there are figures

    out = {}
    for task in dict.fromkeys(r["task"] for r in rows):
        mine = [r for r in rows if r["task"] == task]
        this = [r["wall_s"][sides[0].name] for r in mine]
        entry = {"runs": len(mine), "this_mean_s": statistics.mean(this), "this_median_s": statistics.median(this)}
        if len(sides) > 1:
            other = [r["wall_s"][sides[1].name] for r in mine]
            diff, half = mean_ci([a - b for a, b in zip(this, other)])
            entry.update(
                other_mean_s=statistics.mean(other),
                difference_s=diff,
                difference_ci95_s=half,
                difference_share=diff / statistics.mean(other),
                same_summaries=sum(r["same_summary"] for r in mine),
            )
        out[task] = entry
    return out


def run(args: argparse.Namespace) -> int:
    given = args.tasks or ["tasks/examples/tilted_6dof_flat.yaml"]
    tasks = [bundled(t) for t in given]
    missing = [g for g, t in zip(given, tasks) if not Path(t).is_file()]
    if missing:
        print(f"actsense: error: no such task file: {missing[0]}", file=sys.stderr)
        return 2
    tasks = [str(Path(t).resolve()) for t in tasks]  # both sides run this tree's task files
    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    try:
        res = measure(tasks, seeds, args.set, args.against)
    except (ValueError, RuntimeError) as e:
        print(f"actsense: error: {e}", file=sys.stderr)
        return 2
    changed = [r for r in res["runs"] if not r["same_summary"]]
    if wants_json(args):
        print(json.dumps(res))
        return 1 if changed else 0
    names = res["sides"]
    for r in res["runs"]:
        walls = "  ".join(f"{name} {r['wall_s'][name]:6.2f} s" for name in names)
        same = "" if len(names) < 2 else ("  same summary" if r["same_summary"] else "  SUMMARY DIFFERS")
        alone = "; ".join(f"{name} alone prints {', '.join(labels)}" for name, labels in r["only"].items())
        same += f" ({alone})" if alone else ""
        print(f"{Path(r['task']).name} seed {r['seed']}: {walls}{same}  (load {r['load']:.2f})")
    for task, e in res["by_task"].items():
        line = f"{Path(task).name}: {e['runs']} runs, this tree mean {e['this_mean_s']:.2f} s"
        if len(names) > 1:
            half = e["difference_ci95_s"]
            ci = f" +- {half:.2f}" if half is not None else ""
            line += (
                f", {names[1]} {e['other_mean_s']:.2f} s; this tree - {names[1]} = {e['difference_s']:+.2f}{ci} s "
                f"({100 * e['difference_share']:+.1f} %, 95 % t interval), {e['same_summaries']}/{e['runs']} same summaries"
            )
        print(line)
    return 1 if changed else 0


BENCHMARK = Benchmark(
    "runs",
    "wall time of `actsense run` per task and seed; --against REV: alternated with another commit",
    _arguments,
    run,
)
