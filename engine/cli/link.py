"""`actsense link status|reset tcp://HOST:PORT`: one short session with a robot server (its
robot, limits and safety state; clear a latched protective stop). Light at import: the parser
is built for every command."""

from __future__ import annotations


def add_parser(sub) -> None:
    k = sub.add_parser("link", help="talk to a robot server: its status, or reset a latched protective stop")
    k.add_argument(
        "action",
        choices=["status", "reset"],
        help="status: print the robot, its limits and safety state; reset: clear a latched protective "
        "stop (an operator decision: check the robot first)",
    )
    k.add_argument("address", metavar="tcp://HOST:PORT")
    k.add_argument("--token-file", help="file holding the server's shared secret")
    k.add_argument("--timeout", type=float, default=5.0, help="seconds to wait for each answer (default 5)")
    k.set_defaults(func=cmd_link)


def cmd_link(args) -> int:
    """`actsense link status|reset tcp://HOST:PORT`: one short session with the server."""
    import socket

    from actsense.engine.backends.table import parse_backend
    from actsense.engine.errors import BackendError
    from actsense.engine.wire import protocol as P
    from actsense.engine.backends.connect import read_token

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
        print(
            f"probe     radius {w.probe.radius * 1000:.3f} mm"
            + ("" if w.position is None else f", at {', '.join(f'{v:.4f}' for v in w.position)} m")
        )
        print(f"envelope  {list(env.low)} .. {list(env.high)} m, table at z = {w.limits.table_z:g} m")
        print(
            f"limits    speed <= {w.limits.max_speed:g} m/s, force <= {w.limits.max_force:g} N, "
            f"path <= {w.limits.max_move_s:g} s; heartbeat {w.heartbeat_s:g} s, watchdog {w.watchdog_s:g} s"
        )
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
