"""A bench's trials summarised per task: rates with Wilson intervals, means with t intervals, a table (pure functions)."""

from __future__ import annotations

import statistics

import numpy as np


def _mean_std(values: list[float]) -> tuple[float | None, float | None]:
    if not values:
        return None, None
    return float(np.mean(values)), float(np.std(values))


def _label(trials: dict) -> str:
    """The task's name and its settings that differ from the file: 'task [path=v, ...]'."""
    settings = {
        k: v for k, v in (trials.get("settings") or {}).items() if not (k == "compute_slowdown" and float(v) == 1.0)
    }
    if not settings:
        return trials["task"]
    return f"{trials['task']} [{', '.join(f'{k}={v}' for k, v in settings.items())}]"


def summarize(trials: dict) -> dict:
    """Success rate, target error, actions, contacts, simulated and compute time of one task
    (at one setting), each mean with its 95 % confidence interval: Student t half-widths
    (``*_ci95``) for means, a Wilson score interval for the success rate."""
    from actsense.engine.experiments.stats import mean_ci, wilson

    runs = trials["runs"]
    ok = [r for r in runs if r["localized"]]
    errs = [r["target_error_m"] for r in ok if r["target_error_m"] is not None]
    per_action = [t for r in runs for t in r["compute_per_action_s"]]
    second = [r["second_contact_s"] for r in runs if r["second_contact_s"] is not None]
    e_mean, e_std = _mean_std(errs)
    lo, hi = wilson(len(ok), len(runs))

    def ci(values):
        return mean_ci(values)[1]

    return {
        "task": trials["task"],
        "label": _label(trials),
        "file": trials["file"],
        "settings": trials.get("settings") or {},
        "selector": trials.get("selector"),
        "trials": len(runs),
        "localized": len(ok),
        "errors": len(trials.get("errors") or []),
        "success_rate": len(ok) / len(runs) if runs else 0.0,
        "success_rate_ci95": [lo, hi],
        "target_error_mean_m": e_mean,
        "target_error_ci95_m": ci(errs),
        "target_error_std_m": e_std,
        "target_error_max_m": max(errs) if errs else None,
        "actions_mean": float(np.mean([r["actions"] for r in runs])) if runs else None,
        "actions_ci95": ci([r["actions"] for r in runs]),
        "contacts_mean": float(np.mean([r["contacts"] for r in runs])) if runs else None,
        "total_time_mean_s": float(np.mean([r["time"]["total_s"] for r in runs])) if runs else None,
        "total_time_ci95_s": ci([r["time"]["total_s"] for r in runs]),
        "localized_time_mean_s": mean_ci([r["time"]["total_s"] for r in ok])[0],
        "localized_time_ci95_s": ci([r["time"]["total_s"] for r in ok]),
        "execution_time_mean_s": float(np.mean([r["time"]["execution_s"] for r in runs])) if runs else None,
        "compute_time_mean_s": float(np.mean([r["time"]["compute_s"] for r in runs])) if runs else None,
        "second_contact_mean_s": float(np.mean(second)) if second else None,
        "second_contact_ci95_s": ci(second),
        "compute_per_action_median_s": statistics.median(per_action) if per_action else None,
        "recoveries": int(sum(r["recoveries"] for r in runs)),
        "failed_seeds": [r["seed"] for r in runs if not r["localized"]],
        **calibration(trials),
        **face_counts(runs),
    }


def face_counts(runs: list[dict]) -> dict:
    """With a resting-face DOF (docs/any-face.md): the localized runs on the right face (or one
    alike to it) and on a wrong one; {} when no run has a face, so other summaries keep their keys."""
    faced = [r for r in runs if r.get("face")]
    if not faced:
        return {}
    ok = [r for r in faced if r["localized"] and r["face"].get("right") is not None]
    return {
        "localized_right_face": sum(bool(r["face"]["right"]) for r in ok),
        "localized_wrong_face": sum(not r["face"]["right"] for r in ok),
        "wrong_face_seeds": [r["seed"] for r in ok if not r["face"]["right"]],
    }


def calibration(trials: dict) -> dict:
    """The stop rule's calibration: of the localized runs with a known error, the share whose
    true target error is within the tolerance (to compare with the rule's ``at_least``), its
    95 % Wilson interval, and how many ended beyond twice the tolerance. None without a
    tolerance in ``trials`` (its "tolerance": {"radius", "at_least"}) or without such runs."""
    from actsense.engine.experiments.stats import wilson

    tol = trials.get("tolerance")
    errs = [r["target_error_m"] for r in trials["runs"] if r["localized"] and r["target_error_m"] is not None]
    if not tol or not errs:
        return {
            "calibration": None,
            "calibration_ci95": None,
            "beyond_2x_tolerance": None,
            "at_least": None if not tol else tol["at_least"],
        }
    within = sum(e <= tol["radius"] for e in errs)
    return {
        "calibration": within / len(errs),
        "calibration_ci95": list(wilson(within, len(errs))),
        "beyond_2x_tolerance": sum(e > 2.0 * tol["radius"] for e in errs),
        "at_least": tol["at_least"],
    }


def _calibration_cell(s: dict) -> str:
    """'0.95 (0.83-0.99) / 0.8', or '-' without localized runs."""
    if s.get("calibration") is None:
        return "-"
    lo, hi = s["calibration_ci95"]
    return f"{s['calibration']:.2f} ({lo:.2f}-{hi:.2f}) / {s['at_least']:g}"


def format_table(summaries: list[dict]) -> str:
    """A plain-text table, one row per task (and setting); ± is the 95 % confidence half-width,
    the success column's range its Wilson interval."""
    head = [
        "task",
        "success",
        "95% CI",
        "err mm",
        "err std mm",
        "actions",
        "contacts",
        "t total s",
        "t 2nd s",
        "exec s",
        "compute s",
        "med compute/action ms",
        "calib (CI95) / at_least",
        ">2x tol",
    ]

    def f(v, scale=1.0, fmt="{:.1f}"):
        return "-" if v is None else fmt.format(v * scale)

    def pm(mean, half, scale=1.0, fmt="{:.1f}"):
        if mean is None:
            return "-"
        return f(mean, scale, fmt) + ("" if half is None else " ± " + f(half, scale, fmt))

    def rate(s):
        lo, hi = s.get("success_rate_ci95") or (None, None)
        return "-" if lo is None else f"{lo * 100:.0f}-{hi * 100:.0f}%"

    rows = [
        [
            s.get("label", s["task"]),
            f"{s['localized']}/{s['trials']}"
            + (f" ({s['errors']} err)" if s.get("errors") else "")
            + (f" ({s['localized_wrong_face']} wrong face)" if "localized_wrong_face" in s else ""),
            rate(s),
            pm(s["target_error_mean_m"], s.get("target_error_ci95_m"), 1000, "{:.2f}"),
            f(s["target_error_std_m"], 1000, "{:.2f}"),
            pm(s["actions_mean"], s.get("actions_ci95")),
            f(s["contacts_mean"]),
            pm(s["total_time_mean_s"], s.get("total_time_ci95_s")),
            pm(s["second_contact_mean_s"], s.get("second_contact_ci95_s")),
            f(s["execution_time_mean_s"]),
            f(s["compute_time_mean_s"], 1, "{:.2f}"),
            f(s["compute_per_action_median_s"], 1000, "{:.0f}"),
            _calibration_cell(s),
            f(s.get("beyond_2x_tolerance"), 1, "{:d}"),
        ]
        for s in summaries
    ]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *rows)]
    line = lambda r: "  ".join(str(x).rjust(w) if i else str(x).ljust(w) for i, (x, w) in enumerate(zip(r, widths)))  # noqa: E731
    out = [line(head), line(["-" * w for w in widths])] + [line(r) for r in rows]
    return "\n".join(out)
