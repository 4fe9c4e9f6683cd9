"""`actsense link status --json` (and its alias `--format json`): one JSON object, the same facts
as the text lines, against a real server on loopback."""

from __future__ import annotations

import json

import pytest

from actsense.engine.build.loader import load_task
from actsense.engine.cli.main import main
from actsense.engine.link.drivers.sim import SimDriver
from actsense.engine.link.server import ProbeServer
from conftest import TASKS


@pytest.fixture(scope="module")
def server():
    task = load_task(TASKS / "table2" / "v_block.yaml", ["subtasks.S.particles=2000"])[0]
    with ProbeServer(SimDriver(task, seed=1)).start() as srv:
        yield srv


def _address(server) -> str:
    return f"tcp://{server.address[0]}:{server.address[1]}"


@pytest.mark.parametrize("flag", [["--json"], ["--format", "json"]])
def test_link_status_prints_one_json_object(server, capsys, flag):
    assert main(["link", "status", _address(server), *flag]) == 0
    out = capsys.readouterr().out
    status = json.loads(out)  # the whole of stdout is one object
    assert status["address"] == _address(server)
    assert status["robot"]["driver"] == "sim" and status["robot"]["model"].startswith("actsense simulator")
    assert status["safety"] == "ok" and "reset" not in status
    assert "guarded_move" in status["capabilities"]
    assert status["probe"]["radius"] > 0
    env = status["limits"]["envelope"]
    assert len(env["low"]) == len(env["high"]) == 3 and all(lo < hi for lo, hi in zip(env["low"], env["high"]))
    assert status["heartbeat_s"] < status["watchdog_s"]
    # the text lines say the same
    assert main(["link", "status", _address(server)]) == 0
    text = capsys.readouterr().out
    assert f"probe     radius {status['probe']['radius'] * 1000:.3f} mm" in text
    assert f"safety    {status['safety']}" in text


def test_a_latched_stop_and_its_reset_in_json(server, capsys):
    server.latch("test")
    try:
        assert main(["link", "status", _address(server), "--json"]) == 1
        assert json.loads(capsys.readouterr().out)["safety"] == "protective_stop"
        assert main(["link", "reset", _address(server), "--json"]) == 0
        status = json.loads(capsys.readouterr().out)
        assert status["safety"] == "protective_stop" and status["reset"] == {"done": True, "safety": "ok"}
    finally:
        main(["link", "reset", _address(server)])
        capsys.readouterr()
