"""`actsense calibrate RUN.jsonl...`: the measurement model's settings from runs with a known pose."""

from __future__ import annotations

import json


def add_parser(sub) -> None:
    c = sub.add_parser(
        "calibrate",
        help="estimate the friction mu, sigma_p, sigma_n (each with a 95 %% interval), the normal model, "
        "false-contact and miss rates from run logs whose true pose is known; print the YAML to paste",
    )
    c.add_argument("logs", nargs="+", help="run logs (JSONL) of simulated, physics or measured-pose runs")
    c.add_argument(
        "--friction",
        type=float,
        help="mu for the cone and arc models (default: estimated from the touches, the upper end of its "
        "95 %% interval, or its lower bound when the touches bound it from below only); the estimate is "
        "reported either way",
    )
    c.add_argument("--task", help="the task file (default: the one named in each log's start record)")
    c.add_argument("--seed", type=int, default=0, help="seed of the Monte Carlo normalisation")
    c.add_argument(
        "--json", action="store_true", help="print one JSON object: the estimates and the suggested settings"
    )
    c.set_defaults(func=run)


def run(args) -> int:
    from actsense.engine.tools.calibrate import calibrate, format_report, suggested_settings

    cal = calibrate(args.logs, args.friction, args.task, args.seed)
    if args.json:
        print(json.dumps({**cal, "suggested": suggested_settings(cal)}, indent=2))
    else:
        print(format_report(cal))
    return 0
