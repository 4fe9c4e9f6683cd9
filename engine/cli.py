"""The `actsense` command line: run, bench, validate, schema.

Every user-facing failure is an ActsenseError printed as one clear message; a traceback is a
bug (set ACTSENSE_DEBUG=1 to see one).
"""
from __future__ import annotations

import argparse
import json
import os
import time
import sys
from pathlib import Path

from .errors import ActsenseError, ConfigError, SpecError

EXIT_OK, EXIT_ERRORS, EXIT_UNREADABLE = 0, 1, 2


def _parse_pose(text: str | None) -> dict | None:
    """'x=0.5,y=0.02,yaw=0.1' -> {"x": 0.5, ...}."""
    if not text:
        return None
    out = {}
    for part in text.split(","):
        if "=" not in part:
            raise ConfigError(f"--true-pose: expected DOF=value pairs like x=0.5,y=0,yaw=0.1, got '{part}'")
        k, v = part.split("=", 1)
        try:
            out[k.strip()] = float(v)
        except ValueError:
            raise ConfigError(f"--true-pose: '{v}' is not a number (for {k.strip()})") from None
    return out


def _parse_signals(items: list[str]) -> list[tuple[float, str]]:
    """['stop@30'] -> [(30.0, 'stop')]."""
    out = []
    for item in items:
        name, sep, t = item.partition("@")
        try:
            out.append((float(t) if sep else 0.0, name.strip()))
        except ValueError:
            raise ConfigError(f"--signal: expected NAME@SECONDS, got '{item}'") from None
        if not name.strip():
            raise ConfigError(f"--signal: expected NAME@SECONDS, got '{item}'")
    return out


def _print_warnings(warnings) -> None:
    for w in warnings:
        print(w.format(), file=sys.stderr)


class _Progress:
    """A live progress line on stderr (rewritten in place on a terminal)."""

    def __init__(self, enabled: bool) -> None:
        self.enabled = enabled
        self.tty = sys.stderr.isatty()

    def __call__(self, run, rec) -> None:
        if not self.enabled:
            return
        b = rec["belief"]
        text = (f"[{rec['subtask']}] action {rec['i']:3d}  contacts {run.contacts:3d}  "
                f"mass within tol {b['mass_within'] * 100:5.1f} %  t {rec['timing']['t']:7.1f} s")
        if self.tty:
            print("\r" + text, end="", file=sys.stderr, flush=True)
        else:
            print(text, file=sys.stderr, flush=True)

    def end(self) -> None:
        if self.enabled and self.tty:
            print(file=sys.stderr)


def cmd_run(args) -> int:
    from .loader import load_task
    from .session import make_sim_run

    task, warnings = load_task(args.task, args.set)
    _print_warnings(warnings)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    log_path = args.log or Path("runs") / f"{task.name}-seed{args.seed}-{stamp}-{os.getpid()}.jsonl"
    progress = _Progress(not args.quiet)
    from .backends.factory import backend_factory, task_backend_choice

    choice = task_backend_choice(args.backend, task)
    if choice.kind == "tcp":  # a robot behind `actsense serve` (engine/link)
        from .link.runs import make_remote_run

        run = make_remote_run(task, args.seed, choice.target, token_file=args.token_file, log_path=log_path,
                              compute_slowdown=args.compute_slowdown, on_action=progress, policy=args.policy,
                              signals=_parse_signals(args.signal))
    elif choice.kind == "sim":
        run = make_sim_run(task, args.seed, _parse_pose(args.true_pose), log_path, args.compute_slowdown, progress,
                           policy=args.policy, signals=_parse_signals(args.signal))
    else:  # physics, replay: their engineers' builders in engine/backends/factory.py
        from .session import make_run

        factory = backend_factory(choice, task)
        run = make_run(task, args.seed, backend_factory=factory, true_pose=_parse_pose(args.true_pose),
                               log_path=log_path, compute_slowdown=args.compute_slowdown, on_action=progress,
                               policy=args.policy, signals=_parse_signals(args.signal))
    try:
        result = run.run()
    finally:
        progress.end()
        run.log.close()
    res = result.to_dict()
    if args.json:
        print(json.dumps(res, indent=2))
    else:
        print(_summary(res))
    return EXIT_OK if result.localized else EXIT_ERRORS


def _summary(r: dict) -> str:
    est = ", ".join(f"{k}={v:.4f}" for k, v in r["estimate"].items())
    lines = [
        f"{'LOCALIZED' if r['localized'] else 'NOT LOCALIZED'} ({r['final_state']}) after {r['actions']} actions, "
        f"{r['contacts']} contacts" + (f": {r['reason']}" if r["reason"] else ""),
        f"  estimate      {est}",
    ]
    if r["true_pose"] is not None:
        true = ", ".join(f"{k}={r['true_pose'][k]:.4f}" for k in r["estimate"])
        lines.append(f"  true pose     {true}")
        lines.append(f"  target error  {r['target_error_m'] * 1000:.2f} mm")
    t = r["time"]
    lines += [
        f"  mass within   {r['mass_within'] * 100:.1f} % of the tolerance",
        f"  time          {t['total_s']:.1f} s ({t['execution_s']:.1f} s moving, {t['compute_s']:.2f} s computing)",
        f"  path          {' -> '.join(r['path'])}",
        f"  log           {r['log']}",
    ]
    return "\n".join(lines)


def cmd_bench(args) -> int:
    from .bench import format_table, run_trials, summarize

    seeds = list(range(args.first_seed, args.first_seed + args.seeds))
    summaries = []
    for path in args.tasks:
        def progress(name, seed, res):
            if not args.quiet:
                mark = "ok " if res["localized"] else "FAIL"
                err = res["target_error_m"]
                print(f"  {name} seed {seed:3d}: {mark} {res['actions']:3d} actions, "
                      f"error {err * 1000 if err is not None else float('nan'):.2f} mm, "
                      f"{res['time']['total_s']:.1f} s", file=sys.stderr, flush=True)

        trials = run_trials(path, seeds, args.set, args.log_dir, args.compute_slowdown, progress)
        summaries.append(summarize(trials))
    if args.json:
        print(json.dumps({"seeds": seeds, "compute_slowdown": args.compute_slowdown, "tasks": summaries}, indent=2))
    else:
        print(format_table(summaries))
    return EXIT_OK if all(s["localized"] == s["trials"] for s in summaries) else EXIT_ERRORS


def cmd_validate(args) -> int:
    from .loader import check_file

    worst = EXIT_OK
    report = []
    for path in args.files:
        try:
            _, diags = check_file(path, args.set)
        except SpecError as exc:
            diags = exc.diagnostics
        except ActsenseError as exc:
            report.append({"file": path, "readable": False, "message": str(exc), "diagnostics": []})
            if args.format == "text":
                print(f"{path}: error: {exc}", file=sys.stderr)
            worst = EXIT_UNREADABLE
            continue
        errors = [d for d in diags if d.severity == "error"]
        if errors and worst == EXIT_OK:
            worst = EXIT_ERRORS
        report.append({"file": path, "readable": True, "valid": not errors, "diagnostics": [d.to_dict() for d in diags]})
        if args.format == "text":
            for d in diags:
                print(d.format())
            if not diags:
                print(f"{path}: ok")
    if args.format == "json":
        print(json.dumps({"files": report}, indent=2))
    return worst


def cmd_graph(args) -> int:
    from .drawing import collect, to_dot, to_mermaid, to_png, visited_from_log
    from .loader import _resolve_nested, check_file

    spec, diags = check_file(args.file, args.set)
    if spec is None:
        raise SpecError([d for d in diags if d.severity == "error"])
    drawing = collect(spec, Path(args.file).parent, _resolve_nested)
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
    from .reference import reference_markdown
    from .schema import schema_text

    text = schema_text()
    if args.output == "-":
        sys.stdout.write(text)
        return EXIT_OK
    from .link.protocol import protocol_schema_text
    from .link.protocol_doc import protocol_markdown

    for path, content in ((args.output, text), (args.reference, reference_markdown()),
                          (args.protocol_schema, protocol_schema_text()), (args.protocol_doc, protocol_markdown())):
        if path:
            out = Path(path)
            out.parent.mkdir(parents=True, exist_ok=True)
            out.write_text(content, encoding="utf-8")
            print(f"wrote {out}")
    return EXIT_OK


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="actsense", description="Touch-based active sensing with DOF-decoupling task graphs.")
    sub = p.add_subparsers(dest="command", required=True)

    def overrides(sp):
        sp.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                        help="override a field of the task file, e.g. subtasks.S.particles=5000 (repeatable)")

    r = sub.add_parser("run", help="run a task graph against a backend")
    r.add_argument("task", help="task graph YAML file")
    r.add_argument("--backend", default=None, metavar="BACKEND",
                   help="probe backend: sim, physics, tcp://HOST:PORT (a robot behind `actsense serve`), "
                   "replay:RUN.jsonl (default: the task's backend, else sim)")
    r.add_argument("--token-file", help="tcp backend: file holding the server's shared secret")
    r.add_argument("--seed", type=int, default=0, help="seed of every random stream (default 0)")
    r.add_argument("--true-pose", help="simulated ground truth, e.g. x=0.5,y=0.01,yaw=0.2 (default: drawn by the seed)")
    r.add_argument("--json", action="store_true", help="print one JSON object with the result")
    r.add_argument("--log", help="run log path (JSONL; default runs/<task>-seed<N>.jsonl)")
    r.add_argument("--compute-slowdown", type=float, default=1.0, help="scale compute time on the simulated clock")
    r.add_argument("--quiet", action="store_true", help="no progress line")
    r.add_argument("--policy", help="the named policy (path through the graph) to follow")
    r.add_argument("--signal", action="append", default=[], metavar="NAME@SECONDS",
                   help="raise the operator signal NAME once the run clock passes SECONDS (repeatable)")
    overrides(r)
    r.set_defaults(func=cmd_run)

    b = sub.add_parser("bench", help="seeded trials of task graphs")
    b.add_argument("tasks", nargs="+", help="task graph YAML files")
    b.add_argument("--seeds", type=int, default=20, help="trials per task (default 20)")
    b.add_argument("--first-seed", type=int, default=0)
    b.add_argument("--json", action="store_true")
    b.add_argument("--log-dir", default="runs/bench", help="where run logs go (default runs/bench)")
    b.add_argument("--compute-slowdown", type=float, default=1.0)
    b.add_argument("--quiet", action="store_true")
    overrides(b)
    b.set_defaults(func=cmd_bench)

    v = sub.add_parser("validate", help="check task files; one line per problem")
    v.add_argument("files", nargs="+")
    v.add_argument("--format", choices=["text", "json"], default="text")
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
    s.add_argument("-o", "--output", default="schemas/taskgraph.schema.json", help="output file, or - for stdout")
    s.add_argument("--reference", default="docs/reference.md", help="also write the YAML reference here ('' for no)")
    s.add_argument("--protocol-schema", default="schemas/probe-protocol.schema.json",
                   help="also write the robot link protocol's JSON Schema here ('' for no)")
    s.add_argument("--protocol-doc", default="docs/protocol.md", help="also write docs/protocol.md here ('' for no)")
    s.set_defaults(func=cmd_schema)

    from .link.serve_cli import add_parser as add_serve

    add_serve(sub)
    from .benchmarks import add_parser as add_benchmarks

    add_benchmarks(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except SpecError as exc:
        for d in exc.diagnostics:
            print(d.format(), file=sys.stderr)
        return EXIT_ERRORS
    except ActsenseError as exc:
        print(f"actsense: error: {exc}", file=sys.stderr)
        return EXIT_UNREADABLE
    except KeyboardInterrupt:
        print("\nactsense: interrupted", file=sys.stderr)
        return 130
    except Exception as exc:  # a bug: say so briefly, keep the traceback for ACTSENSE_DEBUG
        if os.environ.get("ACTSENSE_DEBUG"):
            raise
        print(f"actsense: internal error: {type(exc).__name__}: {exc} (a bug; rerun with ACTSENSE_DEBUG=1 "
              "for the traceback and report it)", file=sys.stderr)
        return 3


if __name__ == "__main__":
    sys.exit(main())
