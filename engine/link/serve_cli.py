"""`actsense serve --driver NAME --listen HOST:PORT [--token-file F]`: host a driver over the
probe protocol (docs/protocol.md) until Ctrl-C."""
from __future__ import annotations

import logging
import signal
import sys
import threading

from actsense.primitives.errors import ActsenseError

from ..errors import ConfigError
from .drivers import DRIVERS, build_driver, resolve_driver

DEFAULT_LISTEN = "127.0.0.1:7870"


def parse_listen(text: str) -> tuple[str, int]:
    host, sep, port = text.rpartition(":")
    if not sep or not port.isdigit() or not 0 <= int(port) < 65536:
        raise ConfigError(f"--listen {text}: expected HOST:PORT, e.g. {DEFAULT_LISTEN}")
    return host.strip("[]") or "127.0.0.1", int(port)


def add_parser(sub) -> None:
    s = sub.add_parser("serve", help="host a robot driver over the probe protocol (the robot side of --backend tcp://)")
    s.add_argument("--driver", required=True,
                   help=f"driver: {', '.join(sorted(DRIVERS))}, an installed plugin (entry point group "
                   "actsense.drivers), or module:Class")
    s.add_argument("--listen", default=DEFAULT_LISTEN, metavar="HOST:PORT",
                   help=f"address to listen on (default {DEFAULT_LISTEN}; a non-loopback host needs --token-file)")
    s.add_argument("--token-file", help="file holding the shared secret every client must send (>= 16 characters)")
    s.add_argument("--heartbeat-s", type=float, default=0.5, help="heartbeat period asked of clients, s (default 0.5)")
    s.add_argument("--watchdog-s", type=float, default=2.0,
                   help="stop the motion after this long without a client message, s (default 2)")
    s.add_argument("--task", help="simulated drivers: the task file whose world (mesh, table, workspace) to simulate")
    s.add_argument("--seed", type=int, default=0, help="simulated drivers: the seed, as for `actsense run` (default 0)")
    s.add_argument("--true-pose", help="simulated drivers: ground truth, e.g. x=0.5,y=0.01,yaw=0.2 (default: by seed)")
    s.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                   help="simulated drivers: override a field of the task file (repeatable)")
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

    k = sub.add_parser("link", help="talk to a robot server: its status, or reset a latched protective stop")
    k.add_argument("action", choices=["status", "reset"],
                   help="status: print the robot, its limits and safety state; reset: clear a latched protective "
                   "stop (an operator decision: check the robot first)")
    k.add_argument("address", metavar="tcp://HOST:PORT")
    k.add_argument("--token-file", help="file holding the server's shared secret")
    k.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for each answer (default 5)")
    k.set_defaults(func=cmd_link)


def cmd_serve(args) -> int:
    from ..cli import _parse_pose
    from .server import ProbeServer, read_token_file

    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr,
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    host, port = parse_listen(args.listen)
    token = read_token_file(args.token_file) if args.token_file else None
    args.true_pose_dict = _parse_pose(args.true_pose)
    driver = build_driver(args.driver, args)
    try:
        server = ProbeServer(driver, host, port, token=token, heartbeat_s=args.heartbeat_s, watchdog_s=args.watchdog_s)
    except BaseException:
        driver.close()
        raise
    done = threading.Event()

    def on_signal(signum, frame):
        done.set()

    old = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
    h, p = server.address
    sys.stderr.write(f"actsense serve: driver {driver.info.driver} ({driver.info.model}) on {h}:{p}; "
                     f"connect with --backend tcp://{h}:{p}\n")  # one write: the line stays whole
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


def cmd_link(args) -> int:
    """`actsense link status|reset tcp://HOST:PORT`: one short session with the server."""
    import socket

    from ..backends.factory import parse_backend
    from ..errors import BackendError
    from . import protocol as P
    from .runs import read_token

    choice = parse_backend(args.address if args.address.startswith("tcp://") else f"tcp://{args.address}")
    host, _, port = choice.target.rpartition(":")
    token = read_token(args.token_file) if args.token_file else None
    try:
        sock = socket.create_connection((host.strip("[]"), int(port)), timeout=args.timeout)
    except OSError as exc:
        raise BackendError(f"cannot connect to tcp://{choice.target}: {exc.strerror or exc}") from None
    reader = P.LineReader(sock)

    def expect(*types):
        while True:
            line = reader.readline()
            if line is None:
                raise BackendError(f"tcp://{choice.target} closed the connection")
            msg = P.decode(line, "client")
            if isinstance(msg, P.ErrorMsg):
                raise BackendError(f"tcp://{choice.target}: {msg.code}: {msg.message}")
            if msg.type in types:
                return msg

    try:
        sock.sendall(P.encode(P.Hello(client="actsense link", session=f"link {args.action}", token=token)))
        w = expect("welcome")
        state = expect("state")
        env = w.limits.envelope
        print(f"robot     {w.robot.model} (driver {w.robot.driver}), capabilities {', '.join(w.capabilities)}")
        print(f"probe     radius {w.probe.radius * 1000:.3f} mm"
              + ("" if w.position is None else f", at {', '.join(f'{v:.4f}' for v in w.position)} m"))
        print(f"envelope  {list(env.low)} .. {list(env.high)} m, table at z = {w.limits.table_z:g} m")
        print(f"limits    speed <= {w.limits.max_speed:g} m/s, force <= {w.limits.max_force:g} N, "
              f"path <= {w.limits.max_move_s:g} s; heartbeat {w.heartbeat_s:g} s, watchdog {w.watchdog_s:g} s")
        print(f"safety    {state.safety}")
        code = 0 if state.safety == "ok" else 1
        if args.action == "reset":
            sock.sendall(P.encode(P.ResetMsg(id="reset1")))
            ans = expect("accepted", "rejected")
            if isinstance(ans, P.Rejected):
                print(f"reset     refused: {ans.code}: {ans.message}")
                code = 1
            else:
                print(f"reset     done; safety {expect('state').safety}")
                code = 0
        sock.sendall(P.encode(P.Bye()))
        while reader.readline() is not None:  # the server releases control, then closes
            pass
        return code
    except TimeoutError:
        raise BackendError(f"tcp://{choice.target}: no answer within {args.timeout:g} s") from None
    except P.ProtocolError as exc:
        raise BackendError(f"tcp://{choice.target}: {exc.code}: {exc.message}") from None
    finally:
        sock.close()
