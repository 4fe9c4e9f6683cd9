"""`actsense link status|reset tcp://HOST:PORT`: one short session with a robot server (its
robot, limits and safety state; clear a latched protective stop). Light at import: the parser
is built for every command."""

from __future__ import annotations

import json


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
    k.add_argument(
        "--json",
        action="store_true",
        help="print one JSON object: the robot, its limits, its safety state (and the reset)",
    )
    k.add_argument("--format", choices=["text", "json"], default="text", help="text, or json (the same as --json)")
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
        status = {
            "address": f"tcp://{choice.target}",
            "robot": w.robot.model_dump(mode="json"),
            "capabilities": list(w.capabilities),
            "probe": w.probe.model_dump(mode="json"),
            "position": None if w.position is None else list(w.position),
            "limits": w.limits.model_dump(mode="json"),
            "heartbeat_s": w.heartbeat_s,
            "watchdog_s": w.watchdog_s,
            "safety": state.safety,
        }
        code = 0 if state.safety == "ok" else 1
        if args.action == "reset":
            sock.sendall(P.encode(P.ResetMsg(id="reset1")))
            ans = expect("accepted", "rejected")
            if isinstance(ans, P.Rejected):
                status["reset"] = {"done": False, "code": ans.code, "message": ans.message}
                code = 1
            else:
                status["reset"] = {"done": True, "safety": expect("state").safety}
                code = 0
        print(json.dumps(status, indent=2) if args.json or args.format == "json" else _status_text(status))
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


def _status_text(status: dict) -> str:
    """The status (and the reset's outcome) as aligned lines, as `link status` prints them."""
    robot, limits, env = status["robot"], status["limits"], status["limits"]["envelope"]
    position = status["position"]
    lines = [
        f"robot     {robot['model']} (driver {robot['driver']}), capabilities {', '.join(status['capabilities'])}",
        f"probe     radius {status['probe']['radius'] * 1000:.3f} mm"
        + ("" if position is None else f", at {', '.join(f'{v:.4f}' for v in position)} m"),
        f"envelope  {env['low']} .. {env['high']} m, table at z = {limits['table_z']:g} m",
        f"limits    speed <= {limits['max_speed']:g} m/s, force <= {limits['max_force']:g} N, "
        f"path <= {limits['max_move_s']:g} s; heartbeat {status['heartbeat_s']:g} s, watchdog {status['watchdog_s']:g} s",
        f"safety    {status['safety']}",
    ]
    reset = status.get("reset")
    if reset is not None and not reset["done"]:
        lines.append(f"reset     refused: {reset['code']}: {reset['message']}")
    elif reset is not None:
        lines.append(f"reset     done; safety {reset['safety']}")
    return "\n".join(lines)
