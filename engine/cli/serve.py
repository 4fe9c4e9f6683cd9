"""`actsense serve --driver NAME --listen HOST:PORT [--token-file F]`: host a driver over the
probe protocol (docs/protocol.md) until Ctrl-C."""

from __future__ import annotations

import logging
import signal
import sys
import threading

from actsense.primitives.errors import ActsenseError

from actsense.engine.errors import ConfigError
from actsense.engine.link.drivers import DRIVERS, build_driver, resolve_driver

DEFAULT_LISTEN = "127.0.0.1:7870"


def parse_listen(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) < 65536:
        raise ConfigError(f"--listen {text}: expected HOST:PORT, e.g. {DEFAULT_LISTEN}")
    return host.strip("[]") or "127.0.0.1", int(port)


def add_parser(sub) -> None:
    s = sub.add_parser("serve", help="host a robot driver over the probe protocol (the robot side of --backend tcp://)")
    s.add_argument(
        "--driver",
        required=True,
        help=f"driver: {', '.join(sorted(DRIVERS))}, an installed plugin (entry point group "
        "actsense.drivers), or module:Class",
    )
    s.add_argument(
        "--listen",
        default=DEFAULT_LISTEN,
        metavar="HOST:PORT",
        help=f"address to listen on (default {DEFAULT_LISTEN}; a non-loopback host needs --token-file)",
    )
    s.add_argument("--token-file", help="file holding the shared secret every client must send (>= 16 characters)")
    s.add_argument("--heartbeat-s", type=float, default=0.5, help="heartbeat period asked of clients, s (default 0.5)")
    s.add_argument(
        "--watchdog-s",
        type=float,
        default=2.0,
        help="stop the motion after this long without a client message, s (default 2)",
    )
    s.add_argument(
        "--journal",
        metavar="FILE",
        help="append the result of every move to FILE (one fsync'd JSON line each) and read it back at start: "
        "a move is never run twice, even across a kill of the server, and a simulated driver rebuilds a run's "
        "world from it (docs/protocol.md, result_of)",
    )
    s.add_argument("--task", help="simulated drivers: the task file whose world (mesh, table, workspace) to simulate")
    s.add_argument("--seed", type=int, default=0, help="simulated drivers: the seed, as for `actsense run` (default 0)")
    s.add_argument("--true-pose", help="simulated drivers: ground truth, e.g. x=0.5,y=0.01,yaw=0.2 (default: by seed)")
    s.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="PATH=VALUE",
        help="simulated drivers: override a field of the task file (repeatable)",
    )
    s.add_argument("-v", "--verbose", action="store_true", help="log every connection, move and rejection")
    for name in sorted(DRIVERS):
        try:
            cls = resolve_driver(name)
        except ActsenseError:
            continue  # a driver whose module does not import here adds no options
        add = getattr(cls, "add_arguments", None)
        if add is not None:
            add(s)
    s.set_defaults(func=cmd_serve)


def cmd_serve(args) -> int:
    from actsense.engine.cli.options import parse_pose
    from actsense.engine.link.server import ProbeServer, read_token_file

    logging.basicConfig(
        level=logging.INFO if args.verbose else logging.WARNING,
        stream=sys.stderr,
        format="%(asctime)s %(name)s %(levelname)s %(message)s",
    )
    host, port = parse_listen(args.listen)
    token = read_token_file(args.token_file) if args.token_file else None
    args.true_pose_dict = parse_pose(args.true_pose)
    driver = build_driver(args.driver, args)
    try:
        server = ProbeServer(
            driver,
            host,
            port,
            token=token,
            heartbeat_s=args.heartbeat_s,
            watchdog_s=args.watchdog_s,
            journal=args.journal,
        )
    except BaseException:
        driver.close()
        raise
    done = threading.Event()

    def on_signal(signum, frame):
        done.set()

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    h, p = server.address
    sys.stderr.write(
        f"actsense serve: driver {driver.info.driver} ({driver.info.model}) on {h}:{p}; "
        f"connect with --backend tcp://{h}:{p}\n"
    )  # one write: the line stays whole
    sys.stderr.flush()
    server.start()
    try:
        done.wait()
    finally:
        for sig, handler in old.items():
            signal.signal(sig, handler)
        server.close()
        driver.close()
        print("actsense serve: stopped", file=sys.stderr, flush=True)
    return 0
