"""The `actsense` command line: run, bench, validate, graph, schema, benchmark.

Every user-facing failure is an ActsenseError printed as one clear message; a traceback is a
bug (set ACTSENSE_DEBUG=1 to see one). The exit status says what happened (docs/cli.md):

0 localized (run, bench: every trial), or nothing wrong (validate, graph, schema)
1 not localized: the run ended in `failed` or a user terminal (bench: some trial did)
2 invalid task or invocation: a task file with errors, unreadable, a bad option value
3 runtime or backend fault: the backend or the robot failed, a motion was refused, I/O failed
4 internal error: a bug in actsense or in a plugin (ACTSENSE_DEBUG=1 shows the traceback)
130 interrupted (Ctrl-C)
141 stdout closed by its reader (`| head`): 128 + SIGPIPE, as a Unix tool killed by it; nothing printed
"""

from __future__ import annotations

import argparse
import atexit
import json
import os
import shlex
import signal
import time
import sys
from pathlib import Path

from actsense.engine.cli.options import check_true_pose, parse_pose, parse_signals
from actsense.engine.run.plan import RunPlan
from actsense.engine.spec.safe_names import log_path_in
from actsense.engine.errors import ActsenseError, BackendError, ConfigError, SpecError, WorkspaceError

EXIT_OK, EXIT_NOT_LOCALIZED, EXIT_INVALID, EXIT_FAULT, EXIT_INTERNAL, EXIT_INTERRUPTED = 0, 1, 2, 3, 4, 130
EXIT_CLOSED_STDOUT = 128 + signal.SIGPIPE  # what a shell reports for a tool killed by SIGPIPE


class _Running:
    """Marks the part of a command that drives the robot: an ActsenseError there is a fault
    (exit 3), not an invalid task (exit 2)."""

    active = False

    def __enter__(self):
        _Running.active = True

    def __exit__(self, *exc):
        _Running.active = False


def _print_warnings(warnings) -> None:
    for w in warnings:
        print(w.format(), file=sys.stderr)


def _plugin_warnings() -> None:
    """One line per installed plugin that was refused (a broken or shadowing entry point)."""
    from actsense.engine.build.registry import plugin_problems

    for problem in plugin_problems():
        print(f"actsense: warning: plugin {problem}", file=sys.stderr)


class _Progress:
    """Progress on stderr: on a terminal one line rewritten in place after every action;
    otherwise (a pipe, a CI log) a plain line every ``every`` actions and on entering a subtask."""

    def __init__(self, enabled: bool, stream=None, every: int = 10) -> None:
        self.stream = stream or sys.stderr
        self.enabled = enabled
        self.tty = self.stream.isatty()
        self.every = every
        self.subtask = None
        self.drawn = False

    def __call__(self, run, rec) -> None:
        if not self.enabled:
            return
        text = (
            f"[{rec.subtask}] action {rec.i:3d}  contacts {run.contacts:3d}  "
            f"mass within tol {rec.belief.mass_within * 100:5.1f} %  t {rec.timing.t:7.1f} s"
        )
        if self.tty:
            print("\r\033[K" + text, end="", file=self.stream, flush=True)  # \033[K: erase the old line's tail
            self.drawn = True
        elif rec.subtask != self.subtask or rec.i % self.every == 0:
            print(text, file=self.stream, flush=True)
        self.subtask = rec.subtask

    def end(self) -> None:
        if self.drawn:
            print(file=self.stream)


def cmd_run(args) -> int:
    """`actsense run`: the arguments read into a RunPlan, the run composed and run, the summary."""
    from actsense.engine.build.loader import load_task
    from actsense.engine.run.compose import compose_run
    from actsense.engine.run.listeners import FaultWatch, OnAction

    _plugin_warnings()
    task, warnings = load_task(args.task, args.set)
    _print_warnings(warnings)
    recording, seed = _resume(args, task)
    check_true_pose(task, parse_pose(args.true_pose))
    progress, watch = _Progress(not args.quiet), FaultWatch()
    view = None
    if args.view:
        from actsense.engine.cli.view import open_run_view

        view = open_run_view(task, args)
    plan = RunPlan(
        task,
        seed,
        backend=_backend_choice(args, task),
        true_pose=parse_pose(args.true_pose),
        clock=args.clock,
        compute_slowdown=args.compute_slowdown,
        log_path=args.log or log_path_in("runs", task.name, seed, time.strftime("%Y%m%d-%H%M%S"), os.getpid()),
        listeners=(OnAction(progress), watch) + (() if view is None else (view.feed(),)),
        policy=args.policy,
        signals=tuple(parse_signals(args.signal)),
        resume=recording,
    )
    try:
        with _Running():
            result = compose_run(plan).run()
    except KeyboardInterrupt:
        progress.end()
        _interrupted(args, plan.log_path)
        if view is not None:
            view.close()
        return EXIT_INTERRUPTED
    finally:
        progress.end()
    res = result.to_dict()
    print(json.dumps(res, indent=2) if args.json else _summary(res), flush=view is not None)
    if view is not None:
        from actsense.engine.cli.view import keep_run_view

        keep_run_view(view)
    if watch.fault is not None:  # the backend stopped the run: a fault, not a failed localization
        print(f"actsense: fault: {watch.fault}", file=sys.stderr)
        return EXIT_FAULT
    return EXIT_OK if result.localized else EXIT_NOT_LOCALIZED


def _interrupted(args, log_path) -> None:
    """Ctrl-C during a run: where its log is and the command that carries it on (`--resume`
    replays the logged touches, then goes on live)."""
    print("\nactsense: interrupted", file=sys.stderr)
    if not Path(log_path).is_file():
        return
    words = ["actsense", "run", args.task, "--resume", str(log_path)]
    for flag, value in (("--backend", args.backend), ("--token-file", args.token_file), ("--policy", args.policy)):
        if value:
            words += [flag, value]
    for override in args.set:
        words += ["--set", override]
    print(f"actsense: the run log is {log_path}", file=sys.stderr)
    print(f"actsense: carry on with: {shlex.join(words)}", file=sys.stderr)


def _resume(args, task):
    """-> (the recording `--resume` names, checked against the task and seed, or None; the seed)."""
    if not args.resume:
        return None, 0 if args.seed is None else args.seed
    from actsense.engine.run.resume import load_for_resume

    recording, seed, _ = load_for_resume(args.resume, task, args.seed)
    return recording, seed


def _backend_choice(args, task):
    """`--backend` (else the task's own), with `--token-file` for a robot."""
    from dataclasses import replace

    from actsense.engine.backends.table import parse_backend, task_backend_choice

    choice = parse_backend(args.backend) if args.backend else task_backend_choice(task)
    return replace(choice, token_file=args.token_file) if choice.kind == "tcp" else choice


def _pose_text(pose: dict) -> str:
    """x=0.4731, y=-0.0456, yaw=-0.0842, face=3: the face a stable pose's number, the rest to 0.1 mm."""
    return ", ".join(f"face={int(round(v))}" if k == "face" else f"{k}={v:.4f}" for k, v in pose.items())


def _summary(r: dict) -> str:
    est = _pose_text(r["estimate"])
    lines = [
        f"{'LOCALIZED' if r['localized'] else 'NOT LOCALIZED'} ({r['final_state']}) after {r['actions']} actions, "
        f"{r['contacts']} contacts" + (f": {r['reason']}" if r["reason"] else ""),
        f"  estimate      {est}",
    ]
    face = r.get("face")
    if face is not None:
        alike = "" if len(face["alike"]) < 2 else f", alike to touch: {', '.join(map(str, face['alike']))}"
        lines.append(f"  face          {face['estimate']} ({face['probability'] * 100:.1f} % of the mass{alike})")
    if r["true_pose"] is not None:
        given = face["true_dofs"] if face is not None else r["true_pose"]
        true = _pose_text({k: given[k] for k in r["estimate"]})
        lines.append(
            f"  true pose     {true}" + ("" if face is None else f" ({'right' if face['right'] else 'WRONG'} face)")
        )
        lines.append(f"  target error  {r['target_error_m'] * 1000:.2f} mm")
    lines += _refined_lines(r)
    t = r["time"]
    lines += [
        f"  mass within   {r['mass_within'] * 100:.1f} % of the tolerance",
        f"  time          {t['total_s']:.1f} s ({t['execution_s']:.1f} s moving, {t['compute_s']:.2f} s computing)",
        f"  path          {' -> '.join(r['path'])}",
        f"  log           {r['log']}",
    ]
    return "\n".join(lines)


def _refined_lines(r: dict) -> list[str]:
    """The least-squares refinement beside the filter's estimate (docs/refinement.md)."""
    ref = r.get("refined")
    if not ref:
        return [] if not r.get("noise_alarms") else [f"  noise check   refused `localized` {r['noise_alarms']}x"]
    est = _pose_text(ref["estimate"])
    mm = lambda v: "n/a" if v is None else f"{v * 1000:.2f} mm"  # noqa: E731
    line = f"  refined       {est} ({ref['contacts']} contacts; predicted RMS {mm(ref['target_std_m'])}"
    line += f", Cramér-Rao {mm(ref['crb_target_m'])} at the {ref['crb_at'].replace('_', ' ')}"
    if ref["target_error_m"] is not None:
        line += f", error {mm(ref['target_error_m'])}"
    out = [line + ")"]
    if r.get("noise_alarms"):
        out.append(f"  noise check   refused `localized` {r['noise_alarms']}x: the noise model looked too confident")
    return out


def cmd_bench(args) -> int:
    from actsense.engine.cli.bench import cmd_bench as bench

    return bench(args)  # 0: every trial localized, 1: some did not (engine/cli/bench.py)


def _task_files(paths: list[str]) -> list[str]:
    """The files `validate` checks: each file as given, and every *.yaml below each folder
    (sorted); a folder with none is an invalid invocation."""
    out = []
    for path in paths:
        if Path(path).is_dir():
            found = sorted(str(f) for f in Path(path).rglob("*.yaml") if f.is_file())
            if not found:
                raise ConfigError(f"{path}: no *.yaml task file in this folder")
            out += found
        else:
            out.append(path)
    return out


def cmd_validate(args) -> int:
    from actsense.engine.build.loader import check_file

    _plugin_warnings()
    if args.json:
        args.format = "json"
    worst = EXIT_OK
    report = []
    for path in _task_files(args.files):
        try:
            _, diags = check_file(path, args.set)
        except SpecError as exc:
            diags = exc.diagnostics
        except ActsenseError as exc:
            report.append({"file": path, "readable": False, "message": str(exc), "diagnostics": []})
            if args.format == "text":
                print(f"{path}: error: {exc}", file=sys.stderr)
            worst = EXIT_INVALID
            continue
        errors = [d for d in diags if d.severity == "error"]
        if errors:
            worst = EXIT_INVALID
        report.append(
            {"file": path, "readable": True, "valid": not errors, "diagnostics": [d.to_dict() for d in diags]}
        )
        if args.format == "text":
            for d in diags:
                print(d.format())
            if not diags:
                print(f"{path}: ok")
    if args.format == "json":
        print(json.dumps({"files": report}, indent=2))
    return worst


def cmd_graph(args) -> int:
    from actsense.engine.tools.drawing import collect, to_dot, to_mermaid, to_png, visited_from_log
    from actsense.engine.build.loader import load_graph

    graph, _ = load_graph(args.file, args.set)
    drawing = collect(graph)
    log = visited_from_log(args.log) if args.log else None
    if args.format == "mermaid":
        text = to_mermaid(drawing, log)
    else:
        text = to_dot(drawing, log)
    if args.format == "png":
        out = Path(args.output or Path(args.file).with_suffix(".png").name)
        to_png(text, out)
        print(f"wrote {out}")
    elif args.output:
        Path(args.output).write_text(text, encoding="utf-8")
        print(f"wrote {args.output}")
    else:
        sys.stdout.write(text)
    return EXIT_OK


def cmd_schema(args) -> int:
    from actsense.engine.build.reference import reference_markdown
    from actsense.engine.build.registry import spec_model
    from actsense.engine.spec.schema import schema_text

    text = schema_text(spec_model(args.with_plugins))
    if args.output is None:
        args.output = "-" if args.with_plugins else "schemas/taskgraph.schema.json"
    if args.output == "-":
        sys.stdout.write(text)
        return EXIT_OK
    from actsense.engine.wire.protocol import protocol_schema_text
    from actsense.engine.wire.protocol_doc import protocol_markdown
    from actsense.engine.runlog.records import runlog_schema_text
    from actsense.engine.runlog.runlog_doc import runlog_markdown

    outputs = [(args.output, lambda: text)]
    if not args.with_plugins:  # the schema with plugins is the only output of --with-plugins
        outputs += [
            (args.reference, reference_markdown),
            (args.protocol_schema, protocol_schema_text),
            (args.protocol_doc, protocol_markdown),
            (args.runlog_schema, runlog_schema_text),
            (args.runlog_doc, runlog_markdown),
        ]
    for path, make in outputs:
        if path:
            content = make()
            out = Path(path)
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(content, encoding="utf-8")
            print(f"wrote {out}")
    return EXIT_OK


def _clock_option(p) -> None:
    p.add_argument(
        "--clock",
        choices=["model", "wall"],
        default=None,
        help="how computation is charged to the simulated clock: model (a cost model of the counted "
        "work, fitted by `actsense benchmark clock`: the same seed gives the same run on any machine) "
        "or wall (the measured wall time); default: model for a simulator, real time for a robot",
    )


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    try:
        return version("actsense")
    except PackageNotFoundError:  # run from a source tree that was never installed
        return "unknown (not installed)"


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser; ``command`` (the subcommand about to run, None for all) lets the parser skip
    importing other commands' modules to build their options (`serve` imports its drivers,
    `report` and `plot` the numerical stack), so that `actsense validate` stays fast."""
    p = argparse.ArgumentParser(
        prog="actsense", description="Touch-based active sensing with DOF-decoupling task graphs."
    )
    p.add_argument("--version", action="version", version=f"actsense {_version()}")
    sub = p.add_subparsers(dest="command", required=True)

    def overrides(sp):
        sp.add_argument(
            "--set",
            action="append",
            default=[],
            metavar="PATH=VALUE",
            help="override a field of the task file, e.g. subtasks.S.particles=5000 (repeatable)",
        )

    r = sub.add_parser("run", help="run a task graph against a backend")
    r.add_argument("task", help="task graph YAML file")
    r.add_argument(
        "--backend",
        default=None,
        metavar="BACKEND",
        help="probe backend: sim, physics, tcp://HOST:PORT (a robot behind `actsense serve`), "
        "replay:RUN.jsonl (default: the task's backend, else sim)",
    )
    r.add_argument("--token-file", help="tcp backend: file holding the server's shared secret")
    r.add_argument(
        "--seed", type=int, default=None, help="seed of every random stream (default 0; with --resume, the logged one)"
    )
    r.add_argument(
        "--resume",
        metavar="RUN.jsonl",
        help="replay this run log's executed touches through the filter "
        "(same task, same seed), then carry on live (docs/backends.md#resume-and-replay)",
    )
    r.add_argument("--true-pose", help="simulated ground truth, e.g. x=0.5,y=0.01,yaw=0.2 (default: drawn by the seed)")
    r.add_argument("--json", action="store_true", help="print one JSON object with the result")
    r.add_argument("--log", help="run log path (JSONL; default runs/<task>-seed<N>-<date>-<time>-<pid>.jsonl)")
    r.add_argument("--compute-slowdown", type=float, default=1.0, help="scale compute time on the simulated clock")
    _clock_option(r)
    r.add_argument("--quiet", action="store_true", help="no progress line")
    r.add_argument("--policy", help="the named policy (path through the graph) to follow")
    r.add_argument(
        "--signal",
        action="append",
        default=[],
        metavar="NAME@SECONDS",
        help="raise the operator signal NAME once the run clock passes SECONDS (repeatable)",
    )
    r.add_argument("--view", action="store_true", help="serve a live 3D view of the run in the browser (docs/view.md)")
    r.add_argument("--view-wait", action="store_true", help="with --view: wait for a browser before the first move")
    from actsense.engine.cli.view import view_options  # light: argparse only

    view_options(r, prefix="view-")
    overrides(r)
    r.set_defaults(func=cmd_run)

    b = sub.add_parser("bench", help="seeded trials of task graphs: parallel on Dask, sweeps, results as data")
    b.add_argument("tasks", nargs="+", help="task graph YAML files")
    if command in (None, "bench"):  # its options' module imports the experiments' planning
        from actsense.engine.cli.bench import add_arguments as bench_arguments

        bench_arguments(b)
    overrides(b)
    b.set_defaults(func=cmd_bench)

    v = sub.add_parser("validate", help="check task files; one line per problem")
    v.add_argument("files", nargs="+", help="task graph YAML files, or folders (every *.yaml below them)")
    v.add_argument("--json", action="store_true", help="print one JSON object with every file's diagnostics")
    v.add_argument("--format", choices=["text", "json"], default="text", help="text, or json (the same as --json)")
    overrides(v)
    v.set_defaults(func=cmd_validate)

    g = sub.add_parser("graph", help="draw a task graph (Mermaid, Graphviz dot, or PNG through Graphviz)")
    g.add_argument("file")
    g.add_argument("--format", choices=["mermaid", "dot", "png"], default="mermaid")
    g.add_argument("--log", help="a run log (JSONL): mark the states visited and the arcs taken")
    g.add_argument("-o", "--output", help="output file (default: stdout; for png, FILE.png here)")
    overrides(g)
    g.set_defaults(func=cmd_graph)

    s = sub.add_parser("schema", help="write the JSON Schema of task files and the YAML reference")
    s.add_argument(
        "-o",
        "--output",
        help="output file, or - for stdout (default schemas/taskgraph.schema.json; with --with-plugins, stdout)",
    )
    s.add_argument("--reference", default="docs/reference.md", help="also write the YAML reference here ('' for no)")
    s.add_argument(
        "--protocol-schema",
        default="schemas/probe-protocol.schema.json",
        help="also write the robot link protocol's JSON Schema here ('' for no)",
    )
    s.add_argument("--protocol-doc", default="docs/protocol.md", help="also write docs/protocol.md here ('' for no)")
    s.add_argument(
        "--runlog-schema",
        default="schemas/runlog.schema.json",
        help="also write the run log records' JSON Schema here ('' for no)",
    )
    s.add_argument("--runlog-doc", default="docs/runlog.md", help="also write docs/runlog.md here ('' for no)")
    s.add_argument(
        "--with-plugins",
        action="store_true",
        help="the task schema with the installed plugins' choices (the committed schema has the built-in "
        "ones only); writes nothing else",
    )
    s.set_defaults(func=cmd_schema)

    if command in (None, "serve"):  # serve lists its drivers' options: it imports them
        from actsense.engine.cli.serve import add_parser as add_serve

        add_serve(sub)
    else:
        sub.add_parser("serve", help="host a robot driver over the probe protocol")
    from actsense.engine.cli.link import add_parser as add_link  # light: argparse only

    add_link(sub)
    from actsense.engine.cli.calibrate import add_parser as add_calibrate  # light: argparse only

    add_calibrate(sub)
    from actsense.engine.cli.view import add_parser as add_view  # light: argparse only

    add_view(sub)
    if command in (None, "benchmark"):
        from actsense.engine.tools.benchmarks.registry import add_parser as add_benchmarks

        add_benchmarks(sub)
    else:
        sub.add_parser("benchmark", help="speed/accuracy benchmarks that print figures")
    if command in (None, "report"):
        from actsense.engine.experiments.report import add_parser as add_report

        add_report(sub)
    else:
        sub.add_parser("report", help="HTML + Markdown report of bench results")
    if command in (None, "plot"):
        from actsense.engine.experiments.plot import add_parser as add_plot

        add_plot(sub)
    else:
        sub.add_parser("plot", help="pictures of one run")
    from actsense.engine.cli.export import add_parser as add_export  # light: argparse only

    add_export(sub)
    return p


def _stdout_closed() -> bool:
    """Whether stdout's reader has gone (`actsense ... | head` after head exits): a pipe whose
    read end is closed polls as an error."""
    import select

    try:
        sys.stdout.flush()
    except BrokenPipeError:
        return True
    except (OSError, ValueError):
        return False
    try:
        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLERR)
        return any(ev & select.POLLERR for _, ev in poller.poll(0))
    except (OSError, ValueError, AttributeError):
        return False


def _discard_stdout() -> None:
    """Point stdout at /dev/null, so that Python's flush at exit does not fail on the closed pipe."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (OSError, ValueError):
        pass


def _plugin_of(exc: BaseException) -> str | None:
    """'KIND NAME (entry point)' of the installed plugin whose code raised ``exc`` (the innermost
    frame of the traceback that lies in a plugin's module), else None."""
    from actsense.engine.build.registry import REGISTRIES

    owners = {}
    for kind, registry in REGISTRIES.items():
        for name, entry in registry.plugins().items():
            builder = getattr(entry.build, "__module__", None)
            modules = {builder}
            where = entry.origin  # its entry point; registered in-process: its builder
            if entry.origin != "built-in":
                modules.add(entry.origin.split(":")[0])
            else:
                where = f"{builder}:{getattr(entry.build, '__qualname__', '?')}"
            for module in modules - {None}:
                if module.split(".")[0] == "actsense":
                    continue
                owners.setdefault(module, f"{registry.what} '{name}' ({where})")
    tb, found = exc.__traceback__, None
    while tb is not None:
        module = tb.tb_frame.f_globals.get("__name__", "")
        for owner_module, plugin in owners.items():
            if module == owner_module or module.startswith(owner_module.split(".")[0] + "."):
                found = plugin
        tb = tb.tb_next
    return found


def _broken_pipe() -> int:
    """A BrokenPipeError: stdout's reader left (quietly, 141), or another pipe or socket (a fault)."""
    if not _stdout_closed():
        print("actsense: fault: broken pipe (the other end closed the connection)", file=sys.stderr)
        return EXIT_FAULT
    _discard_stdout()
    return EXIT_CLOSED_STDOUT


def _bug(exc: Exception) -> int:
    """An unexpected exception: one line naming the plugin it came from, else actsense."""
    plugin = _plugin_of(exc)
    if plugin is not None:
        print(
            f"actsense: error in the plugin {plugin}: {type(exc).__name__}: {exc} (a bug in that plugin, "
            "not in actsense; rerun with ACTSENSE_DEBUG=1 for the traceback and report it to its authors)",
            file=sys.stderr,
        )
    else:
        print(
            f"actsense: internal error: {type(exc).__name__}: {exc} (a bug; rerun with ACTSENSE_DEBUG=1 "
            "for the traceback and report it)",
            file=sys.stderr,
        )
    return EXIT_INTERNAL


def _command(words: list[str]) -> str | None:
    """The command word of a command line (its first word that is not an option)."""
    return next((w for w in words if not w.startswith("-")), None)


def main(argv: list[str] | None = None) -> int:
    """Run one command; every outcome is an exit status (module docstring, docs/cli.md)."""
    command = _command(sys.argv[1:] if argv is None else argv)
    try:
        args = build_parser(command).parse_args(argv)
    except SystemExit as exc:  # argparse: --help (0) or a usage error (2, an invalid invocation)
        return EXIT_OK if not exc.code else EXIT_INVALID
    try:
        return args.func(args)
    except SpecError as exc:
        for d in exc.diagnostics:
            print(d.format(), file=sys.stderr)
        return EXIT_INVALID
    except (BackendError, WorkspaceError) as exc:
        print(f"actsense: fault: {exc}", file=sys.stderr)
        return EXIT_FAULT
    except ActsenseError as exc:
        print(f"actsense: {'fault' if _Running.active else 'error'}: {exc}", file=sys.stderr)
        return EXIT_FAULT if _Running.active else EXIT_INVALID
    except BrokenPipeError:
        return _broken_pipe()
    except OSError as exc:  # a log or an output file that cannot be written, a lost connection
        print(f"actsense: fault: {exc}", file=sys.stderr)
        return EXIT_FAULT
    except KeyboardInterrupt:
        print("\nactsense: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Exception as exc:  # a bug: say so briefly, keep the traceback for ACTSENSE_DEBUG
        if os.environ.get("ACTSENSE_DEBUG"):
            raise
        return _bug(exc)
    finally:
        _Running.active = False


#: commands whose process ends without the interpreter's teardown (``entry``)
_QUICK_END = frozenset({"run"})


class _End:
    """The status ``entry`` ends the process with once the exit handlers have run (None: the
    interpreter's own ending)."""

    status: int | None = None


def entry() -> None:
    """The `actsense` console script: ``main()``'s status as the process's exit status.

    After `run`, the interpreter's teardown (every module and object freed one by one, which
    takes longer than the run's last touches once the compiled kernels are loaded) is skipped:
    the process ends when every exit handler has run and stdout and stderr are flushed
    (``_end_now``). Threads are joined and exit handlers run as in any ending; a file still
    open for writing (whose buffer only the teardown would write) keeps the usual ending."""
    if _command(sys.argv[1:]) in _QUICK_END:
        atexit.register(_end_now)  # the first one registered: it runs after all the others
    code = main()
    _End.status = code
    sys.exit(code)


def _end_now() -> None:
    status = _End.status
    if status is None or _open_for_writing():
        return
    try:
        sys.stdout.flush()
        sys.stderr.flush()
    except (OSError, ValueError):  # a stream that cannot take its last bytes: the usual ending says so
        return
    os._exit(status)


def _open_for_writing() -> bool:
    """True when a regular file is open for writing (or this cannot be told: no /proc)."""
    import stat

    try:
        fds = os.listdir("/proc/self/fd")
    except OSError:
        return True
    for fd in fds:
        try:
            if not stat.S_ISREG(os.fstat(int(fd)).st_mode):
                continue
            with open(f"/proc/self/fdinfo/{fd}") as info:
                flags = next(int(line.split()[1], 8) for line in info if line.startswith("flags:"))
        except (OSError, ValueError, StopIteration):
            continue  # closed meanwhile (the listing's own descriptor)
        if flags & (os.O_WRONLY | os.O_RDWR):
            return True
    return False


if __name__ == "__main__":
    entry()
