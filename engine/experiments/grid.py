"""Sweeps: ``--grid dotted.path=v1,v2,...`` (repeatable) -> the Cartesian product of settings.

``compute_slowdown`` is an axis like any other (``--grid compute_slowdown=1,4,16`` or
``--compute-slowdown 1,4,16``); every other path is a task-file override applied as
``--set path=value`` would be.
"""

from __future__ import annotations

import itertools

from actsense.engine.errors import ConfigError

SLOWDOWN = "compute_slowdown"


def split_values(text: str) -> list[str]:
    """'1,2,[0.1, 0.2]' -> ['1', '2', '[0.1, 0.2]']: commas inside brackets or braces stay."""
    out, depth, cur = [], 0, ""
    for ch in text:
        if ch in "[{(":
            depth += 1
        elif ch in "]})":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur.strip())
            cur = ""
        else:
            cur += ch
    out.append(cur.strip())
    return out


def parse_axis(text: str, flag: str = "--grid") -> tuple[str, list[str]]:
    """'subtasks.S.particles=5000,20000' -> ('subtasks.S.particles', ['5000', '20000'])."""
    path, sep, values = text.partition("=")
    path = path.strip()
    vals = split_values(values) if sep else []
    if not path or not vals or any(v == "" for v in vals):
        raise ConfigError(f"{flag} {text}: expected dotted.path=v1,v2,... e.g. subtasks.S.particles=5000,20000")
    if len(set(vals)) != len(vals):
        raise ConfigError(f"{flag} {text}: a value is repeated")
    return path, vals


def slowdown_values(values: list[str], flag: str = "--compute-slowdown") -> list[float]:
    out = []
    for v in values:
        try:
            f = float(v)
        except ValueError:
            raise ConfigError(f"{flag}: '{v}' is not a number") from None
        if not f >= 0:  # NaN fails this too
            raise ConfigError(f"{flag}: {v} must be 0 (compute is free) or more")
        out.append(f)
    return out


def expand(grid: list[str], compute_slowdown: str | None = None) -> list[dict]:
    """The settings of every grid point, in order (the last axis varies fastest).

    Each point is {path: value-text, ..., "compute_slowdown": float}."""
    axes: dict[str, list] = {}
    if compute_slowdown is not None:
        axes[SLOWDOWN] = slowdown_values(split_values(str(compute_slowdown)))
    for item in grid:
        path, vals = parse_axis(item)
        if path in axes:
            what = "(also --compute-slowdown)" if path == SLOWDOWN else "twice"
            raise ConfigError(f"--grid {item}: the axis {path} is given {what}")
        axes[path] = slowdown_values(vals, f"--grid {path}") if path == SLOWDOWN else vals
    axes.setdefault(SLOWDOWN, [1.0])
    names = list(axes)
    return [dict(zip(names, combo)) for combo in itertools.product(*(axes[n] for n in names))]


def overrides_of(settings: dict) -> list[str]:
    """The task-file overrides of a grid point ('path=value'), compute_slowdown left out."""
    return [f"{k}={v}" for k, v in settings.items() if k != SLOWDOWN]
