"""Option values shared by several commands: a pose written as DOF=value pairs, operator signals."""

from __future__ import annotations

from actsense.engine.errors import ConfigError


def parse_pose(text: str | None) -> dict | None:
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


def parse_signals(items: list[str]) -> list[tuple[float, str]]:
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


def check_true_pose(task, given: dict | None) -> None:
    """ConfigError when a `--true-pose` DOF lies outside every space of the task that has it: the
    belief is drawn inside the spaces, so the run could never localize (one line, naming the
    space's range as FILE:LINE:COL)."""
    from actsense.engine.build.checks import pose_outside_spaces
    from actsense.engine.spec.yamlio import load_yaml

    if not given:
        return
    spaces = {}
    for sub in task.subtasks.values():
        sp = sub.space
        spaces[sp.name] = {d: (float(lo), float(hi)) for d, lo, hi in zip(sp.dofs, sp.low, sp.high)}
    problems = pose_outside_spaces(given, spaces)
    if not problems:
        return
    dof, why = problems[0]
    name = next(n for n, r in spaces.items() if dof in r)
    file, line, col = load_yaml(task.file).marks.locate(("spaces", name, dof), "value")
    raise ConfigError(f"{file}:{line}:{col}: --true-pose {dof}: {why}")
