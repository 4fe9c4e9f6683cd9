"""Results as data: one row per trial, to Parquet (pyarrow) or CSV, and back.

Columns (``COLUMNS``): scalars as they are; every other field of a run's result (estimate,
true pose, path, per-action compute times, ...) as a JSON string, so that CSV and Parquet hold
the same table and ``run_from_row`` gives back what ``bench.summarize`` reads.
While a bench runs, each finished row is also appended to ``RESULTS.partial.jsonl`` (flushed),
so a killed bench can be resumed; the final file replaces it.
"""

from __future__ import annotations

import csv
import json
import math
import os
from pathlib import Path

from actsense.engine.errors import ConfigError
from actsense.engine.experiments.deps import require

# name -> type; "json" columns hold JSON text. The order is the file's column order.
COLUMNS: dict[str, str] = {
    "task": "str",
    "file": "str",
    "settings": "str",
    "compute_slowdown": "float",
    "seed": "int",
    "selector": "str",
    "tolerance_m": "float",
    "at_least": "float",
    "localized": "bool",
    "final_state": "str",
    "reason": "str",
    "target_error_m": "float",
    "mass_within": "float",
    "actions": "int",
    "contacts": "int",
    "second_contact_s": "float",
    "total_s": "float",
    "execution_s": "float",
    "compute_s": "float",
    "recoveries": "int",
    "path": "str",
    "policy": "str",
    "log": "str",
    "estimate": "json",
    "true_pose": "json",
    "target_estimate": "json",
    "particles": "json",
    "compute_per_action_s": "json",
    "error": "str",
    "wall_s": "float",
}
# measured on the wall clock or naming a file: never part of a trial's identity
NONDETERMINISTIC = ("wall_s", "compute_per_action_s", "log")


def row_from_result(base: dict, res: dict, wall_s: float) -> dict:
    """A run's result dict (RunResult.to_dict() + compute_per_action_s) -> a flat row."""
    row = dict(base)
    for k, v in res.items():
        if k == "time":
            row.update(total_s=v["total_s"], execution_s=v["execution_s"], compute_s=v["compute_s"])
        elif k == "path":
            row["path"] = " -> ".join(v)
        elif k == "refined" and isinstance(v, dict):  # its solver's wall time is not the trial's
            row[k] = {name: x for name, x in v.items() if name != "wall_s"}
        else:
            row[k] = v
    row["error"] = None
    row["wall_s"] = wall_s
    return _encode(row)


def _encode(row: dict) -> dict:
    """Non-scalar fields (and fields not in COLUMNS) become JSON text."""
    out = {}
    for k, v in row.items():
        kind = COLUMNS.get(k, "json")
        out[k] = json.dumps(v) if kind == "json" and v is not None and not isinstance(v, str) else v
    return out


def run_from_row(row: dict) -> dict:
    """A row -> the run dict ``bench.summarize`` reads (the inverse of row_from_result)."""
    run = {}
    for k, v in row.items():
        if k in ("total_s", "execution_s", "compute_s"):
            continue
        kind = COLUMNS.get(k, "json")
        run[k] = json.loads(v) if kind == "json" and isinstance(v, str) else v
    run["time"] = {
        "total_s": row.get("total_s"),
        "execution_s": row.get("execution_s"),
        "compute_s": row.get("compute_s"),
    }
    run["path"] = (row.get("path") or "").split(" -> ") if row.get("path") else []
    run["reason"] = run.get("reason") or ""
    run.setdefault("compute_per_action_s", [])
    if run["compute_per_action_s"] is None:
        run["compute_per_action_s"] = []
    return run


def _columns(rows: list[dict]) -> list[str]:
    extra = sorted({k for r in rows for k in r} - set(COLUMNS))
    return list(COLUMNS) + extra


def _parse(kind: str, text: str):
    if text == "":
        return None
    if kind == "int":
        return int(text)
    if kind == "float":
        return float(text)
    if kind == "bool":
        return text in ("True", "true", "1")
    return text


def write_results(path: str | Path, rows: list[dict]) -> Path:
    """Write ``rows`` to ``path``: .parquet (pyarrow) or .csv; atomically (a temp file renamed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cols = _columns(rows)
    tmp = path.with_name(path.name + ".tmp")
    if path.suffix == ".parquet":
        pa = require("pyarrow", "writing Parquet results")
        pq = require("pyarrow.parquet", "writing Parquet results")
        types = {"str": pa.string(), "json": pa.string(), "int": pa.int64(), "float": pa.float64(), "bool": pa.bool_()}
        schema = pa.schema([(c, types[COLUMNS.get(c, "json")]) for c in cols])
        table = pa.Table.from_pylist([{c: r.get(c) for c in cols} for r in rows], schema=schema)
        pq.write_table(table, tmp)
    elif path.suffix == ".csv":
        with tmp.open("w", newline="", encoding="utf-8") as f:
            w = csv.DictWriter(f, fieldnames=cols)
            w.writeheader()
            for r in rows:
                w.writerow({c: ("" if r.get(c) is None else r.get(c)) for c in cols})
    else:
        raise ConfigError(f"--results {path}: use a .parquet or .csv file")
    os.replace(tmp, path)
    return path


def read_results(path: str | Path) -> list[dict]:
    """The rows of a results file (.parquet or .csv), plus any partial rows beside it."""
    path = Path(path)
    rows: list[dict] = []
    if path.exists():
        if path.suffix == ".parquet":
            pq = require("pyarrow.parquet", "reading Parquet results")
            try:
                rows = pq.read_table(path).to_pylist()
            except Exception as exc:  # noqa: BLE001 (pyarrow raises several kinds)
                raise ConfigError(f"{path}: not a readable Parquet file ({exc})") from None
        elif path.suffix == ".csv":
            with path.open(newline="", encoding="utf-8") as f:
                reader = csv.DictReader(f)
                if reader.fieldnames is None or not {"file", "settings", "seed"} <= set(reader.fieldnames):
                    raise ConfigError(f"{path}: not an actsense results file (no file/settings/seed columns)")
                for line_no, rec in enumerate(reader, start=2):
                    try:
                        rows.append({k: _parse(COLUMNS.get(k, "json"), v) for k, v in rec.items()})
                    except ValueError as exc:
                        raise ConfigError(f"{path}:{line_no}: {exc}") from None
        else:
            raise ConfigError(f"{path}: use a .parquet or .csv file")
        for r in rows:  # NaN read back from CSV/Parquet floats stays None
            for k, v in r.items():
                if isinstance(v, float) and math.isnan(v):
                    r[k] = None
    rows += read_partial(partial_path(path))
    if not rows and not path.exists():
        raise ConfigError(f"{path}: no such results file")
    return rows


def partial_path(path: str | Path) -> Path:
    path = Path(path)
    return path.with_name(path.name + ".partial.jsonl")


def read_partial(path: Path) -> list[dict]:
    if not path.exists():
        return []
    rows = []
    with path.open(encoding="utf-8") as f:
        for line in f:
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:  # a torn last line of a killed bench
                break
    return rows


class PartialWriter:
    """Appends each finished row to RESULTS.partial.jsonl (flushed), so nothing finished is lost."""

    def __init__(self, results: Path) -> None:
        self.path = partial_path(results)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f = self.path.open("a", encoding="utf-8")

    def write(self, row: dict) -> None:
        self._f.write(json.dumps(row) + "\n")
        self._f.flush()

    def close(self, remove: bool) -> None:
        self._f.close()
        if remove:
            self.path.unlink(missing_ok=True)


def dedupe(rows: list[dict]) -> list[dict]:
    """One row per trial key; a row without an error wins over one with, the later over the earlier."""
    best: dict = {}
    for r in rows:
        k = (r["file"], r["settings"], int(r["seed"]))
        if k not in best or not r.get("error") or best[k].get("error"):
            best[k] = r
    return list(best.values())


def group(rows: list[dict]) -> list[dict]:
    """Rows -> one ``trials`` dict per (file, settings) as bench.summarize reads them, in order of
    first appearance; rows with an error are counted apart (``errors``)."""
    groups: dict = {}
    for r in rows:
        k = (r["file"], r["settings"])
        g = groups.setdefault(
            k,
            {
                "task": r.get("task"),
                "file": r["file"],
                "settings": json.loads(r["settings"]),
                "selector": r.get("selector"),
                "runs": [],
                "errors": [],
            },
        )
        if r.get("tolerance_m") is not None and "tolerance" not in g:  # the stop rule, for calibration
            g["tolerance"] = {"radius": float(r["tolerance_m"]), "at_least": float(r["at_least"])}
        if r.get("error"):
            g["errors"].append({"seed": r["seed"], "error": r["error"]})
        else:
            g["task"] = r.get("task") or g["task"]
            g["selector"] = r.get("selector") or g["selector"]
            g["runs"].append(run_from_row(r))
    for g in groups.values():
        g["runs"].sort(key=lambda run: run["seed"])
    return list(groups.values())


def identity(row: dict) -> dict:
    """The fields that must agree between two runs of the same trial (wall-clock ones left out)."""
    return {k: v for k, v in row.items() if k not in NONDETERMINISTIC}
