"""Every `actsense benchmark` prints one JSON object with --json (or --format json), on sizes
small enough for the suite; and the update profile's stages add up to its total."""

from __future__ import annotations

import json

import pytest

from actsense.engine.cli.main import main
from actsense.engine.tools.benchmarks.registry import benchmarks


def _json_of(capsys, argv: list[str], code: int = 0) -> dict:
    assert main(argv) == code
    out = capsys.readouterr().out
    return json.loads(out)  # the whole of stdout is one object


@pytest.mark.parametrize("name", sorted(benchmarks()))
def test_every_benchmark_takes_json_and_its_format_alias(name):
    import argparse

    from actsense.engine.tools.benchmarks.base import wants_json

    p = argparse.ArgumentParser()
    benchmarks()[name].add_arguments(p)
    assert wants_json(p.parse_args(["--json"])) and wants_json(p.parse_args(["--format", "json"]))
    assert not wants_json(p.parse_args([]))


def test_meshes_json(capsys):
    r = _json_of(capsys, ["benchmark", "meshes", "--only", "empty", "open_shell", "--json"])
    assert [m["mesh"] for m in r["meshes"]] == ["empty", "open_shell"]
    assert r["meshes"][0]["outcome"] == "error" and r["meshes"][1]["outcome"] == "warnings"
    assert all(m["seconds"] >= 0 and m["peak_mib"] >= 0 for m in r["meshes"])
    again = _json_of(capsys, ["benchmark", "meshes", "--only", "empty", "--format", "json"])
    assert again["meshes"][0]["messages"] == r["meshes"][0]["messages"]


def test_link_json(capsys):
    r = _json_of(capsys, ["benchmark", "link", "--moves", "6", "--soak-every", "3", "--target-ms", "1e9", "--json"])
    assert r["moves"] == 6 and r["met"] is True
    assert [s["moves"] for s in r["soak"]] == [3, 6]
    assert r["link_cost_ms"]["median"] <= r["link_cost_ms"]["max"]


def test_geometry_json(capsys):
    argv = ["benchmark", "geometry", "--only", "notched_cube", "--sizes", "200", "--no-large", "--no-pipeline"]
    r = _json_of(capsys, argv + ["--json"])
    (mesh,) = r["kernel"]["meshes"]
    assert mesh["name"] == "notched_cube" and [q["n"] for q in mesh["queries"]] == [200]
    assert mesh["queries"][0]["nearest"]["grid_x"] > 0 and r["pipeline"] is None


def test_geometry_unknown_mesh_is_one_line(capsys):
    assert main(["benchmark", "geometry", "--only", "no_such_part", "--json"]) != 0
    err = capsys.readouterr().err
    assert "no_such_part" in err and "Traceback" not in err


def test_update_profile_json_stages_add_up(capsys):
    argv = ["benchmark", "update-profile", "--particles", "400", "--repeats", "1"]
    argv += ["--candidates", "2", "--hypotheses", "4", "--outcome-particles", "40", "--format", "json"]
    r = _json_of(capsys, argv)
    for case in ("contact", "miss"):
        b = r["update"][case]
        assert b["missing"] == []
        assert sum(s["ms"] for s in b["stages"]) == pytest.approx(b["total_ms"])
        assert sum(s["share"] for s in b["stages"]) == pytest.approx(1.0)
        assert all(s["ms"] >= 0 for s in b["stages"][:-1])
    stages = {s["stage"]: s for s in r["update"]["contact"]["stages"]}
    assert stages["contact point term: nearest kernel"]["calls"] >= 1
    assert stages["normal term (friction arc model)"]["calls"] >= 1
    assert r["update"]["miss"]["stages"][0]["calls"] == 1  # the observation checks, once
    d = r["decision"]
    assert d["missing"] == [] and sum(s["share"] for s in d["stages"]) == pytest.approx(1.0)
    assert {s["stage"]: s["calls"] for s in d["stages"]}["entropy (Boers et al.)"] == 2  # one per candidate


def test_stage_timer_is_exclusive_and_restores():
    import time
    import types

    from actsense.engine.tools.benchmarks.stages import Stage, StageTimer

    ns = types.SimpleNamespace()
    ns.inner = lambda: time.sleep(0.02)
    ns.outer = lambda: (time.sleep(0.01), ns.inner())
    original = ns.inner
    timer = StageTimer([Stage("inner", ns, "inner"), Stage("outer", ns, "outer"), Stage("gone", ns, "nope")])
    with timer:
        ns.outer()
    assert ns.inner is original and timer.missing == ["SimpleNamespace.nope"]
    assert 0.02 <= timer.seconds["inner"] < 0.2
    assert 0.01 <= timer.seconds["outer"] < timer.seconds["inner"]  # its child's time taken off


def test_pace_rows_ratio_against_the_target_either_way():
    from actsense.engine.tools.benchmarks.pace import format_pace, rows_of

    rows = {r["key"]: r for r in rows_of({"contact_update_ms": 16.0, "grid_nearest_x": 1500.0, "warm_run_s": 1.2})}
    assert rows["contact_update_ms"]["ratio"] == 2.0 and rows["contact_update_ms"]["met"] is False
    assert rows["grid_nearest_x"]["ratio"] == 2.0 and rows["grid_nearest_x"]["met"] is False  # at least 3,000x
    assert rows["warm_run_s"]["ratio"] == pytest.approx(0.8) and rows["warm_run_s"]["met"] is True
    assert rows["decision_s"]["value"] is None and rows["decision_s"]["met"] is None
    text = format_pace({"cores": 2, "load_before": 0.5, "load_after": 0.7, "rows": list(rows.values())})
    assert "16 ms" in text and "not met" in text and "decision" not in text  # unmeasured rows are left out
    assert "this machine's speed" not in text  # not measured: not printed


def test_pace_prints_this_machine_s_own_speed_before_and_after():
    from actsense.engine.tools.benchmarks.pace import format_pace, machine_ms, rows_of

    before, after = machine_ms(repeats=1), machine_ms(repeats=1)
    assert set(before) == {"python_ms", "numpy_ms"} and all(0.0 < v < 60_000.0 for v in before.values())
    r = {"cores": 2, "load_before": 0.5, "load_after": 0.7, "machine_before": before, "machine_after": after}
    text = format_pace({**r, "rows": rows_of({"warm_run_s": 1.2})})
    assert f"pure Python {before['python_ms']:.1f} / {after['python_ms']:.1f}" in text, text
    assert f"numpy {before['numpy_ms']:.1f} / {after['numpy_ms']:.1f}" in text, text


def test_pace_time_to_the_first_move_is_a_fresh_process_s_start_up():
    from actsense.engine.tools.benchmarks.pace import first_move_s

    t = first_move_s(1)
    assert 0.0 < t < 120.0


def test_pace_a_failing_fresh_process_is_one_error_naming_it():
    from actsense.engine.errors import ActsenseError
    from actsense.engine.tools.benchmarks.pace import _python

    with pytest.raises(ActsenseError, match=r"benchmark pace: a fresh process failed \(exit 1\): .*ZeroDivisionError"):
        _python("1 / 0")
