"""`actsense view RUN.jsonl` (a recorded or still-growing run log) and `actsense run --view`: the
run in 3D in a browser (engine/tools/view, on viser: the extra ``view``). Light at import: the
parser is built for every command."""

from __future__ import annotations

import sys
import threading
import time

DEFAULT_PORT = 8080


def add_parser(sub) -> None:
    v = sub.add_parser(
        "view", help="a run log in 3D in the browser: scrub a recorded run, or follow one still being written"
    )
    v.add_argument("log", metavar="RUN.jsonl", help="a run log (followed while it grows, until its end record)")
    v.add_argument("--task", help="the task file (default: the one the log names)")
    v.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="the overrides the run used, if they change the geometry",
    )
    view_options(v, prefix="")
    v.add_argument(
        "--wait-start",
        type=float,
        default=10.0,
        metavar="SECONDS",
        help="how long to wait for a log that has no start record yet (default 10)",
    )
    v.set_defaults(func=cmd_view)


def view_options(p, prefix: str) -> None:
    """--[view-]host and --[view-]port (``prefix`` 'view-' on `run`)."""
    p.add_argument(f"--{prefix}host", default="127.0.0.1", help="address to serve the page on (default 127.0.0.1)")
    p.add_argument(
        f"--{prefix}port",
        type=int,
        default=DEFAULT_PORT,
        help=f"port of the page (default {DEFAULT_PORT}, the next free one if taken; 0: any free port)",
    )


def cmd_view(args) -> int:
    from actsense.engine.experiments.scene import load_task_of
    from actsense.engine.tools.view.feed import LogFollower, wait_for_start
    from actsense.engine.tools.view.page import RunView, viser_module

    viser_module()  # the missing extra before anything is read
    follower = LogFollower(args.log)
    first = wait_for_start(follower, args.wait_start)
    task = load_task_of(args.log, args.task or first[0].file, args.set)
    view = RunView(task, host=args.host, port=args.port)
    reader = threading.Thread(target=follower.follow, args=(view.queue, first), name="actsense-view-log", daemon=True)
    reader.start()
    print(f"actsense: the view of {args.log} is at {view.url} (Ctrl-C to stop)", file=sys.stderr, flush=True)
    try:
        serve_until_interrupted()
    finally:
        follower.stop()
        view.close()
    return 0


def open_run_view(task, args):
    """`run --view`: the page, its URL on stderr; with --view-wait, once a browser has it open."""
    from actsense.engine.tools.view.page import RunView

    view = RunView(task, host=args.view_host, port=args.view_port)
    print(f"actsense: the live view is at {view.url}", file=sys.stderr, flush=True)
    if args.view_wait:
        print("actsense: waiting for a browser to open it before the first move", file=sys.stderr, flush=True)
        view.wait_for_browser()
    return view


def keep_run_view(view) -> None:
    """After the run: the page stays up (to scrub the run) until Ctrl-C."""
    view.done.wait(timeout=5)
    print(f"actsense: the run is over; its view stays at {view.url} (Ctrl-C to stop)", file=sys.stderr, flush=True)
    try:
        serve_until_interrupted()
    finally:
        view.close()


def serve_until_interrupted() -> None:
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        print(file=sys.stderr)
