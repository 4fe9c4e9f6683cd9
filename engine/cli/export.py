"""`actsense export RUN.jsonl --mcap OUT.mcap`: a run log in the formats robotics tools open
(MCAP with Foxglove's schemas; engine/tools/export_mcap.py). Light at import: the parser is
built for every command."""

from __future__ import annotations

import json
import sys


def add_parser(sub) -> None:
    e = sub.add_parser(
        "export", help="write a run log as an MCAP file (Foxglove schemas: scene, particles, transforms, metrics)"
    )
    e.add_argument("log", metavar="RUN.jsonl", help="a run log (a log cut off mid-run is exported as far as it goes)")
    e.add_argument("--mcap", required=True, metavar="OUT.mcap", help="the MCAP file to write")
    e.add_argument("--task", help="the task file (default: the one the log's start record names)")
    e.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="the overrides the run used, if they change the geometry",
    )
    e.add_argument("--json", action="store_true", help="print one JSON object: the file, its topics and their counts")
    e.add_argument("--format", choices=["text", "json"], default="text", help="text, or json (the same as --json)")
    e.set_defaults(func=cmd_export)


def cmd_export(args) -> int:
    from actsense.engine.tools.export_mcap import export_mcap

    summary = export_mcap(args.log, args.mcap, task_file=args.task, overrides=args.set)
    if summary.note:
        print(f"actsense: warning: {args.log}: {summary.note}", file=sys.stderr)
    if args.json or args.format == "json":
        print(json.dumps(summary.to_dict(), indent=2))
        return 0
    total = sum(summary.messages.values())
    print(
        f"wrote {summary.path} ({summary.bytes / 1024:.1f} KiB): {summary.actions} actions, {total} messages"
        + ("" if summary.complete else " (the log ends mid-run)")
    )
    for topic, n in summary.messages.items():
        print(f"  {topic:<17} {n:5d}  {summary.to_dict()['schemas'][topic]}")
    return 0
