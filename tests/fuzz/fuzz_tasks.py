"""A mutation fuzzer for task files and `--set` overrides, through the real CLI entry.

Every case is a bundled task (tasks/*/*.yaml) mutated: keys dropped, duplicated, retyped and
renamed; random scalars; huge and tiny numbers; NaN and inf; unicode; deep nesting; truncated
or garbled text; alias bombs; broken `--set` overrides. Each is run through
`actsense.engine.cli.main.main([...])` in this process (`validate`, `validate --format json`,
`graph`, a short `run`) under a per-case timer, with stdout and stderr captured. A case
passes when it answers with exit code 0, 1 or 2 inside the time limit and prints neither a
traceback nor "internal error".

    python tests/fuzz/fuzz_tasks.py --cases 10000 --seed 0     # from the repository root
    python -m tests.fuzz.fuzz_tasks --cases 500 --show 5       # same thing

It prints the counts by exit code, tracebacks, internal errors, timeouts, the slowest cases,
and each failing case (its command and the file it wrote, kept under --keep DIR).
The same seed gives the same cases. tests/test_fuzz.py runs a few hundred of them.
"""

from __future__ import annotations

import argparse
import contextlib
import copy
import io
import json
import math
import os
import shutil
import signal
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import yaml

ROOT = Path(__file__).resolve().parents[2]
TASKS = sorted(p for p in (ROOT / "tasks").glob("*/*.yaml"))
LIMIT_S = 2.0

# --- the pools mutations draw from ---------------------------------------------------------

NUMBERS = [
    0,
    -1,
    1,
    2,
    3,
    7,
    10**6,
    10**30,
    -(10**30),
    2**63,
    1e308,
    -1e308,
    1e-308,
    5e-324,
    1e-12,
    -1e-12,
    0.5,
    -0.5,
    math.nan,
    math.inf,
    -math.inf,
    1e400,
]
STRINGS = [
    "",
    " ",
    "nan",
    ".nan",
    "inf",
    "-.inf",
    "null",
    "~",
    "yes",
    "on",
    "0x1F",
    "1e999",
    "x" * 300,
    "🦄",
    "∞",
    "\u202e",
    "e\u0301",
    "日本語",
    "\t",
    "a\nb",
    "../../../tmp/x",
    "/dev/zero",
    "*",
    "<<",
    "localized",
    "failed",
    "random",
    "contact",
    "object",
    "S",
    "C1",
    "zigzag",
    "auto",
]
KEYS = [
    "",
    "🦄",
    "x",
    "yaw",
    "space",
    "spaces",
    "subtasks",
    "arcs",
    "when",
    "to",
    "from",
    "graph",
    "file",
    "particles",
    "model",
    "kind",
    "<<",
    "~",
    "null",
    "true",
    "1",
    "__class__",
]


def _scalar(rng: np.random.Generator):
    r = rng.integers(6)
    if r == 0:
        return NUMBERS[rng.integers(len(NUMBERS))]
    if r == 1:
        return STRINGS[rng.integers(len(STRINGS))]
    if r == 2:
        return float(rng.normal() * 10.0 ** int(rng.integers(-10, 10)))
    if r == 3:
        return int(rng.integers(-1000, 100000))
    if r == 4:
        return bool(rng.integers(2))
    return None


def _random_value(rng: np.random.Generator, depth: int = 0):
    r = rng.integers(5 if depth < 3 else 1)
    if r <= 1:
        return _scalar(rng)
    if r == 2:
        return [_random_value(rng, depth + 1) for _ in range(rng.integers(0, 4))]
    if r == 3:
        return {KEYS[rng.integers(len(KEYS))]: _random_value(rng, depth + 1) for _ in range(rng.integers(0, 3))}
    return {}


# --- walking the data ----------------------------------------------------------------------


def _paths(data, prefix=()):
    """Every (path, value) below `data` (mappings and lists), parents before children."""
    out = []
    items = data.items() if isinstance(data, dict) else enumerate(data) if isinstance(data, list) else ()
    for k, v in items:
        out.append(((*prefix, k), v))
        out.extend(_paths(v, (*prefix, k)))
    return out


def _parent(data, path):
    cur = data
    for k in path[:-1]:
        cur = cur[k]
    return cur


def _pick(rng, data):
    paths = _paths(data)
    return paths[rng.integers(len(paths))][0] if paths else None


# --- mutations on data ---------------------------------------------------------------------


def m_drop(rng, data):
    p = _pick(rng, data)
    if p is not None:
        parent = _parent(data, p)
        del parent[p[-1]]
    return data


def m_rename(rng, data):
    p = _pick(rng, data)
    if p is None or not isinstance(_parent(data, p), dict):
        return data
    parent = _parent(data, p)
    old = p[-1]
    r = rng.integers(3)
    if r == 0 and isinstance(old, str) and old:  # a typo
        i = int(rng.integers(len(old)))
        new = old[:i] + old[i + 1 :] if rng.integers(2) else old[:i] + "x" + old[i:]
    elif r == 1:
        new = KEYS[rng.integers(len(KEYS))]
    else:
        new = str(old).upper()
    parent[new] = parent.pop(old)
    return data


def m_retype(rng, data):
    p = _pick(rng, data)
    if p is None:
        return data
    parent = _parent(data, p)
    v = parent[p[-1]]
    choices = [str(v), [v], {"k": v}, None, 1, 1.5, True, "", [], {}]
    parent[p[-1]] = choices[rng.integers(len(choices))]
    return data


def m_scalar(rng, data):
    p = _pick(rng, data)
    if p is not None:
        _parent(data, p)[p[-1]] = _scalar(rng)
    return data


def m_number(rng, data):
    """Replace a number with an extreme one (huge, tiny, NaN, inf, negative)."""
    nums = [p for p, v in _paths(data) if isinstance(v, (int, float)) and not isinstance(v, bool)]
    if nums:
        p = nums[rng.integers(len(nums))]
        _parent(data, p)[p[-1]] = NUMBERS[rng.integers(len(NUMBERS))]
    return data


def m_random(rng, data):
    p = _pick(rng, data)
    if p is not None:
        _parent(data, p)[p[-1]] = _random_value(rng)
    return data


def m_deep(rng, data):
    p = _pick(rng, data)
    if p is not None:
        v = _parent(data, p)[p[-1]]
        for _ in range(int(rng.choice([5, 30, 70, 200]))):
            v = [v] if rng.integers(2) else {"k": v}
        _parent(data, p)[p[-1]] = v
    return data


def m_list(rng, data):
    lists = [p for p, v in _paths(data) if isinstance(v, list)]
    if lists:
        p = lists[rng.integers(len(lists))]
        v = _parent(data, p)[p[-1]]
        r = rng.integers(3)
        _parent(data, p)[p[-1]] = [] if r == 0 else (v * int(rng.integers(2, 50)))[:2000] if r == 1 else v[:1]
    return data


def m_swap(rng, data):
    a, b = _pick(rng, data), _pick(rng, data)
    if a is None or b is None or a[: len(b)] == b or b[: len(a)] == a:
        return data
    pa, pb = _parent(data, a), _parent(data, b)
    pa[a[-1]], pb[b[-1]] = copy.deepcopy(pb[b[-1]]), copy.deepcopy(pa[a[-1]])
    return data


def m_nested_file(rng, data):
    """Make a subtask a nested graph in a file: itself, a missing one, a directory, /dev/zero."""
    subs = data.get("subtasks") if isinstance(data, dict) else None
    if isinstance(subs, dict) and subs:
        name = list(subs)[rng.integers(len(subs))]
        target = ["case.yaml", "missing.yaml", "../meshes", "/dev/zero", "../meshes/v_block.stl", "", "case.yaml"]
        subs[name] = {"graph": {"file": target[rng.integers(len(target))]}}
    return data


DATA_MUTATIONS = [m_drop, m_rename, m_retype, m_scalar, m_number, m_random, m_deep, m_list, m_swap, m_nested_file]

# --- mutations on text ---------------------------------------------------------------------


def t_duplicate_line(rng, text):
    lines = text.splitlines(keepends=True)
    i = int(rng.integers(len(lines)))
    return "".join(lines[: i + 1] + [lines[i]] + lines[i + 1 :])


def t_truncate(rng, text):
    return text[: int(rng.integers(len(text)))]


def t_insert(rng, text):
    junk = [
        "\t",
        "\x00",
        "\ufeff",
        "🦄",
        ":",
        "- ",
        "{",
        "[",
        "&a ",
        "*a",
        "!!python/object:os.system ",
        "%YAML 1.1\n",
        "---\n",
        "\r",
        "'",
        '"',
        "#",
        "? ",
        "|\n",
        ">-\n",
        "\\",
        "!!binary ",
        "<<: *x\n",
    ]
    i = int(rng.integers(len(text) + 1))
    return text[:i] + junk[rng.integers(len(junk))] + text[i:]


def t_indent(rng, text):
    lines = text.splitlines(keepends=True)
    i = int(rng.integers(len(lines)))
    lines[i] = " " * int(rng.integers(1, 5)) + lines[i] if rng.integers(2) else lines[i].lstrip()
    return "".join(lines)


TEXT_MUTATIONS = [t_duplicate_line, t_truncate, t_insert, t_indent]

ALIAS_BOMB = (
    "\n".join(
        ['a: &a ["lol","lol","lol","lol","lol","lol","lol","lol","lol"]']
        + [f"{c}: &{c} [{', '.join(['*' + p] * 10)}]" for p, c in zip("abcdefgh", "bcdefghi")]
    )
    + "\n"
)
SPECIAL = {
    "alias_bomb": lambda text: ALIAS_BOMB,
    "empty": lambda text: "",
    "comment": lambda text: "# nothing here\n",
    "top_list": lambda text: "- a\n- b\n",
    "top_scalar": lambda text: "42\n",
    "huge": lambda text: text + ("# " + "x" * 1000 + "\n") * 300,
    "deep_flow": lambda text: "a: " + "[" * 3000 + "]" * 3000 + "\n",
    "deep_block": lambda text: "".join(" " * i + f"k{i}:\n" for i in range(200)),
    "two_docs": lambda text: text + "\n---\n" + text,
    "bomb_in_task": lambda text: (
        text + "\n" + ALIAS_BOMB.replace("a:", "zz:").replace("&a", "&za").replace("*a,", "*za,")
    ),
    "python_tag": lambda text: text + "\nevil: !!python/object/apply:os.system ['true']\n",
}

# --- broken --set overrides ----------------------------------------------------------------

SET_SHAPES = [
    "{p}={v}",
    "{p}",
    "={v}",
    "{p}.={v}",
    ".{p}={v}",
    "{p}..x={v}",
    "{p}.0.0={v}",
    "{p}.999={v}",
    "{p}.-1={v}",
    "{p} = {v}",
    "🦄={v}",
]
SET_VALUES = [
    "",
    "[",
    "{",
    "]",
    "1e400",
    ".nan",
    "-.inf",
    "abc",
    "null",
    "[1, 2",
    "{a: 1}",
    "&a [*a]",
    "*x",
    "!!python/name:os.system",
    "'",
    "10**9",
    "2000000000",
    "-5",
    "0",
    "[[[[[[[[[[]]]]]]]]]]",
    "🦄",
    "\x00",
    ALIAS_BOMB.replace("\n", " "),
]


def _override(rng, data) -> str:
    paths = [".".join(str(k) for k in p) for p, _ in _paths(data)] or ["x"]
    p = paths[rng.integers(len(paths))]
    v = SET_VALUES[rng.integers(len(SET_VALUES))] if rng.integers(3) else json.dumps(_random_value(rng))
    return SET_SHAPES[rng.integers(len(SET_SHAPES))].format(p=p, v=v)


# --- cases ---------------------------------------------------------------------------------


@dataclass
class Case:
    index: int
    seed_task: str
    mutations: list[str]
    text: str
    command: str  # validate | validate-json | graph | run
    overrides: list[str] = field(default_factory=list)

    def argv(self, path: Path) -> list[str]:
        sets = [a for o in self.overrides for a in ("--set", o)]
        if self.command == "validate":
            return ["validate", str(path), *sets]
        if self.command == "validate-json":
            return ["validate", "--format", "json", str(path), *sets]
        if self.command == "graph":
            return ["graph", str(path), *sets]
        return ["run", str(path), "--quiet", "--log", str(path.with_suffix(".jsonl")), *RUN_SMALL, *sets]


#: keeps the short runs short: few particles, a few actions (sets that name no subtask are
#: harmless to tasks without one: they fail validation, which is an answer too)
RUN_SMALL = ["--set", "limits.max_actions=2"]


def _dump(data) -> str:
    try:
        return yaml.safe_dump(data, sort_keys=False, allow_unicode=True, width=200)
    except RecursionError:  # nested beyond PyYAML's representer: JSON is YAML too
        old = sys.getrecursionlimit()
        sys.setrecursionlimit(max(old, 50_000))
        try:
            return json.dumps(data, ensure_ascii=False)
        finally:
            sys.setrecursionlimit(old)


def make_case(index: int, seed: int) -> Case:
    """Case `index` of the sequence with master `seed` (independent of every other case)."""
    rng = np.random.default_rng([seed, index])
    task = TASKS[int(rng.integers(len(TASKS)))]
    text = task.read_text(encoding="utf-8")
    data = yaml.safe_load(text)
    names: list[str] = []
    r = rng.uniform()
    if r < 0.05:
        key = list(SPECIAL)[rng.integers(len(SPECIAL))]
        text, names = SPECIAL[key](text), [key]
    else:
        if r < 0.9:
            for _ in range(int(rng.integers(1, 4))):
                m = DATA_MUTATIONS[rng.integers(len(DATA_MUTATIONS))]
                data = m(rng, data)
                names.append(m.__name__)
            text = _dump(data)
        if r >= 0.7:
            m = TEXT_MUTATIONS[rng.integers(len(TEXT_MUTATIONS))]
            text = m(rng, text) if text else text
            names.append(m.__name__)
    c = rng.uniform()
    command = "validate" if c < 0.6 else "validate-json" if c < 0.7 else "graph" if c < 0.8 else "run"
    overrides = (
        [_override(rng, data if isinstance(data, dict) else {}) for _ in range(int(rng.integers(0, 3)))]
        if command != "run" or rng.uniform() < 0.8
        else []
    )
    if command != "run" and rng.uniform() < 0.5:
        overrides = []
    if command == "run" and not overrides:  # a run of a valid mutated task: keep it small
        subs = data.get("subtasks") if isinstance(data, dict) else None
        if isinstance(subs, dict):
            overrides = [
                f"subtasks.{s}.particles=300"
                for s in list(subs)[:2]
                if isinstance(subs[s], dict) and "graph" not in subs[s]
            ]
    return Case(index, task.relative_to(ROOT).as_posix(), names, text, command, overrides)


# --- running -------------------------------------------------------------------------------


class _Timeout(BaseException):
    """Raised by the alarm inside a case that runs too long (not an Exception: main must not catch it)."""


_ARMED = [False]  # the alarm raises only while a case runs


def _alarm(signum, frame):
    if _ARMED[0]:
        raise _Timeout()


@dataclass
class Outcome:
    index: int
    code: int | str
    seconds: float
    traceback: bool
    internal: bool
    argv: list[str]
    detail: str = ""
    cpu: float = 0.0  # CPU seconds of this process during the case (a loaded machine inflates wall time)

    @property
    def ok(self) -> bool:
        return self.code in (0, 1, 2, "started") and not self.traceback and not self.internal

    @property
    def slow(self) -> bool:
        return self.seconds > LIMIT_S


def workdir() -> Path:
    """A scratch folder laid out like tasks/ (its meshes linked), where cases are written."""
    d = Path(tempfile.mkdtemp(prefix="actsense-fuzz-"))
    (d / "meshes").symlink_to(ROOT / "tasks" / "meshes")
    (d / "t").mkdir()
    return d


class _StartWatcher:
    """Stops a `run` case (SIGALRM to the main thread) as soon as its log holds the `start` record."""

    def __init__(self, log: Path) -> None:
        import threading

        self.log, self.seen, self._done = log, None, threading.Event()
        self._main = threading.main_thread().ident
        self._thread = threading.Thread(target=self._watch, daemon=True)
        self._thread.start()

    def _watch(self) -> None:
        while not self._done.wait(0.005):
            if _started(self.log):
                self.seen = time.perf_counter()
                signal.pthread_kill(self._main, signal.SIGALRM)
                return

    def stop(self) -> None:
        self._done.set()
        self._thread.join()


def _started(log: Path) -> bool:
    try:
        first = log.read_bytes().split(b"\n", 1)
        return len(first) == 2 and json.loads(first[0]).get("type") == "start"
    except (OSError, ValueError):
        return False


def run_case(case: Case, work: Path, limit: float | None = None) -> Outcome:
    """Write the case's file, run the CLI on it in-process, classify what came back.

    An alarm stops a case after `limit` s (default: 4 x LIMIT_S; a `run` case LIMIT_S). A `run`
    of a valid task is answered when the run has begun (its `start` record is in the log):
    stopped there, it counts as "started"; a valid task's run is as long as its own limits say.
    `seconds` is the time the case took."""
    from actsense.engine.cli.main import main

    if limit is None:
        limit = LIMIT_S if case.command == "run" else 4 * LIMIT_S
    path = work / "t" / "case.yaml"
    path.with_suffix(".jsonl").unlink(missing_ok=True)
    path.write_text(case.text, encoding="utf-8", errors="surrogatepass")
    argv = case.argv(path)
    out, err = io.StringIO(), io.StringIO()
    old = signal.signal(signal.SIGALRM, _alarm)
    signal.setitimer(signal.ITIMER_REAL, limit)
    t0, c0 = time.perf_counter(), time.process_time()
    _ARMED[0] = True
    watcher = _StartWatcher(path.with_suffix(".jsonl")) if case.command == "run" else None
    code: int | str
    detail = ""
    try:
        with (
            contextlib.redirect_stdout(out),
            contextlib.redirect_stderr(err),
            contextlib.chdir(work) if hasattr(contextlib, "chdir") else contextlib.nullcontext(),
        ):
            try:
                code = main(argv)
            except SystemExit as e:  # argparse: usage error
                code = e.code if isinstance(e.code, int) else 2
    except _Timeout:
        code = "timeout"
        if case.command == "run" and _started(path.with_suffix(".jsonl")):
            code = "started"  # a valid task: the run began within the limit (its own limits end it)
    except BaseException as e:  # an exception that escaped main: a bug
        code = "escaped"
        detail = f"{type(e).__name__}: {e}"
    finally:
        _ARMED[0] = False
        signal.setitimer(signal.ITIMER_REAL, 0)
        if watcher is not None:
            watcher.stop()
        signal.signal(signal.SIGALRM, old)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - c0
    if code == "started" and watcher is not None and watcher.seen is not None:
        seconds = watcher.seen - t0
    text = out.getvalue() + err.getvalue()
    internal = "internal error" in text
    if internal and not detail:
        detail = next(line for line in text.splitlines() if "internal error" in line)
    return Outcome(
        case.index,
        code,
        seconds,
        "Traceback (most recent call last)" in text or code == "escaped",
        internal,
        argv,
        detail,
        cpu,
    )


def run_subprocess_case(case: Case, work: Path, limit: float = 60.0) -> Outcome:
    """The same case through a fresh `python -m actsense.engine.cli.main` process."""
    import subprocess

    path = work / "t" / "case.yaml"
    path.write_text(case.text, encoding="utf-8", errors="surrogatepass")
    argv = case.argv(path)
    t0 = time.perf_counter()
    env = {k: v for k, v in os.environ.items() if k != "ACTSENSE_DEBUG"}
    p = subprocess.run(
        [sys.executable, "-m", "actsense.engine.cli.main", *argv],
        capture_output=True,
        text=True,
        timeout=limit,
        cwd=work,
        env=env,
    )
    text = p.stdout + p.stderr
    return Outcome(
        case.index,
        p.returncode,
        time.perf_counter() - t0,
        "Traceback (most recent call last)" in text,
        "internal error" in text,
        argv,
        p.stderr.strip().splitlines()[-1] if p.stderr.strip() else "",
    )


def warm_up(work: Path, tasks=None) -> None:
    """Import, compile and build each bundled mesh's kernels once (as any long-lived process
    would have them), so that the first case of each task is not charged for it."""
    for task in tasks if tasks is not None else TASKS:
        run_case(Case(-1, "", [], task.read_text(), "validate"), work, limit=120.0)
        run_case(Case(-1, "", [], task.read_text(), "run"), work, limit=120.0)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=1000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--first", type=int, default=0, help="index of the first case")
    ap.add_argument("--show", type=int, default=10, help="failing cases to print")
    ap.add_argument("--keep", help="copy each failing case's file into this folder")
    ap.add_argument("--progress", type=int, default=500, help="print a line every N cases (0: never)")
    args = ap.parse_args(argv)
    work = workdir()
    try:
        warm_up(work)
        outcomes: list[Outcome] = []
        t_start = time.perf_counter()
        for i in range(args.first, args.first + args.cases):
            case = make_case(i, args.seed)
            o = run_case(case, work)
            outcomes.append(o)
            if not o.ok or o.slow:
                if args.keep:
                    Path(args.keep).mkdir(parents=True, exist_ok=True)
                    (Path(args.keep) / f"case{i}.yaml").write_text(case.text, encoding="utf-8", errors="surrogatepass")
                    (Path(args.keep) / f"case{i}.txt").write_text(" ".join(o.argv) + "\n" + o.detail + "\n")
            if args.progress and (len(outcomes) % args.progress == 0):
                print(f"  {len(outcomes)} cases, {time.perf_counter() - t_start:.0f} s", file=sys.stderr, flush=True)
        report(outcomes, args.show, args.seed)
        return 0 if all(o.ok and not o.slow for o in outcomes) else 1
    finally:
        shutil.rmtree(work, ignore_errors=True)


def report(outcomes: list[Outcome], show: int = 10, seed: int = 0) -> None:
    by_code: dict = {}
    for o in outcomes:
        by_code[o.code] = by_code.get(o.code, 0) + 1
    secs = np.array([o.seconds for o in outcomes] or [0.0])  # a started run: the time to its start
    slow = sorted(outcomes, key=lambda o: -o.seconds)[:3]
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    cpus = np.array([o.cpu for o in outcomes] or [0.0])
    print(f"fuzz: {len(outcomes)} cases (seed {seed}); load average now {load:.1f} on {os.cpu_count()} CPUs")
    print("  exit codes     " + ", ".join(f"{k}: {v}" for k, v in sorted(by_code.items(), key=lambda kv: str(kv[0]))))
    print(f"  tracebacks     {sum(o.traceback for o in outcomes)}")
    print(f"  internal errors {sum(o.internal for o in outcomes)}")
    print(f"  over {LIMIT_S:g} s      {int(np.sum(secs > LIMIT_S))} wall, {int(np.sum(cpus > LIMIT_S))} CPU")
    print(f"  runs started   {by_code.get('started', 0)} (a valid task's run, stopped once its log began)")
    print(
        f"  time per answer median {np.median(secs) * 1000:.0f} ms, p99 {np.quantile(secs, 0.99) * 1000:.0f} ms, "
        f"max {secs.max() * 1000:.0f} ms (wall); CPU median {np.median(cpus) * 1000:.0f} ms, "
        f"max {cpus.max() * 1000:.0f} ms"
    )
    for o in slow:
        print(
            f"  slowest: case {o.index}, {o.seconds:.2f} s wall, {o.cpu:.2f} s CPU, exit {o.code}: actsense {o.argv[0]} "
            f"{' '.join(a for a in o.argv[2:] if a != '--set')[:100]}"
        )
    bad = [o for o in outcomes if not o.ok or o.slow]
    for o in bad[:show]:
        print(
            f"  FAIL case {o.index}: exit {o.code}, {o.seconds:.2f} s, traceback={o.traceback}, "
            f"internal={o.internal}: {o.detail[:300]}"
        )


if __name__ == "__main__":
    if __package__ in (None, ""):
        sys.path.insert(0, str(ROOT))
    sys.exit(main())
