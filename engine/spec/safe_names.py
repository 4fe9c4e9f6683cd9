"""Names that become file names: task names are safe identifiers, run logs stay in their folder.

A task's `name` goes into the default run log path (`runs/<name>-seed<N>-...jsonl`) and into
bench tables; a name such as `../../../tmp/x` would write outside `runs/`. `validate` refuses
such a name (`name_diagnostics`), and `log_path_in` builds log paths that cannot leave their
folder whatever the name (a task file's stem, when no name is given, passes through it too).
"""

from __future__ import annotations

import re
from pathlib import Path

from actsense.engine.errors import ConfigError

#: a task name: letters, digits, `_`, `-` and `.`, not starting with `.` or `-`, at most 64 long
SAFE_NAME = re.compile(r"^[A-Za-z0-9_][A-Za-z0-9_.-]{0,63}$")


def name_problem(name: str) -> str | None:
    """Why `name` is not a safe task name, or None when it is."""
    if SAFE_NAME.match(name):
        return None
    if not name:
        return "the task name is empty"
    if len(name) > 64:
        return f"the task name is {len(name)} characters long; at most 64"
    bad = sorted({c for c in name if not re.match(r"[A-Za-z0-9_.-]", c)})
    shown = " ".join(repr(c) for c in bad[:5])
    if bad:
        return (
            f"the task name {name!r} has characters a file name cannot safely hold ({shown}); "
            f"use letters, digits, '_', '-' and '.'"
        )
    return f"the task name {name!r} must start with a letter, a digit or '_'"


def name_diagnostics(spec, loaded) -> list:
    """Diagnostics (at the `name` value) for an unsafe explicit task name; [] otherwise."""
    from actsense.engine.spec.diagnostics import Diagnostic

    name = getattr(spec, "name", None)
    if name is None:
        return []
    problem = name_problem(name)
    if problem is None:
        return []
    file, line, col = loaded.marks.locate(("name",), "value")
    return [Diagnostic(file, line, col, "error", f"name: {problem} (it is used in run log file names)", ("name",))]


def safe_component(text: str) -> str:
    """`text` with every character outside [A-Za-z0-9_.-] replaced by `_` (never empty, never
    `.`/`..`, at most 64 characters)."""
    out = re.sub(r"[^A-Za-z0-9_.-]", "_", text)[:64].lstrip(".-")
    return out or "task"


def log_path_in(folder: str | Path, name: str, seed: int, stamp: str, pid: int) -> Path:
    """`folder/<name>-seed<seed>-<stamp>-<pid>.jsonl`, a path that is inside `folder` for any
    `name` (unsafe characters become `_`); ConfigError should it still resolve elsewhere."""
    folder = Path(folder)
    path = folder / f"{safe_component(name)}-seed{int(seed)}-{safe_component(stamp)}-{int(pid)}.jsonl"
    root = folder.resolve()
    if path.resolve().parent != root:
        raise ConfigError(f"the run log path {path} would leave the log folder {folder}")
    return path
