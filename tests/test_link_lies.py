"""A robot that reports the impossible: each lying `result` ends the run as a fault (stop sent,
link closed, `fault` record, exit 3) and nothing more is moved, not even home; legal results,
and every result of the real simulator driver, are accepted."""

from __future__ import annotations

import json

import numpy as np
import pytest

from actsense.engine.backends.base import BackendFault
from actsense.engine.backends.remote import RemoteBackend, RemoteTimeouts
from actsense.engine.backends.result_checks import CONTACT_TOL, PATH_TOL, check_result
from actsense.engine.build.loader import load_task
from actsense.engine.link.drivers.sim import SimDriver
from actsense.engine.link.drivers.base import Contact, MoveResult
from actsense.engine.link.server import ProbeServer
from actsense.engine.runlog.jsonl import read_records
from actsense.engine.wire import protocol as P
from actsense.primitives.actions import GuardedMove
from conftest import TASKS
from linkutil import FakeServer, RawClient, RecordingDriver, make_remote_run, welcome_for

TASK_FILE = TASKS / "table2" / "v_block.yaml"
FAST = ["subtasks.S.particles=2000"]
QUICK = RemoteTimeouts(connect=2.0, handshake=2.0, ack=1.0, move_slack=0.0, move_margin=0.5)
LIE_AT = 2  # the first move's result is a legal miss, the second's the lie


@pytest.fixture(scope="module")
def task():
    return load_task(TASK_FILE, FAST)[0]


# ------------------------------------------------------------ what a scripted robot answers


def _path(m: dict) -> tuple[np.ndarray, np.ndarray]:
    """(K, 3) waypoints and (K-1,) guarded speeds of a guarded_move message."""
    w = np.array([wp["p"] for wp in m["waypoints"]], dtype=float)
    return w, np.array([wp["speed"] for wp in m["waypoints"][1:]], dtype=float)


def _duration(w: np.ndarray, speeds: np.ndarray) -> float:
    """s along the guarded path at its speeds (no more than the engine expects)."""
    return float(np.sum(np.linalg.norm(np.diff(w, axis=0), axis=1) / speeds))


def _miss(m: dict) -> dict:
    """A legal miss: the path ran to its end."""
    w, speeds = _path(m)
    length = float(np.sum(np.linalg.norm(np.diff(w, axis=0), axis=1)))
    return {
        "type": "result",
        "v": 1,
        "id": m["id"],
        "outcome": "no_contact",
        "stop_position": w[-1].tolist(),
        "travelled": length,
        "duration_s": _duration(w, speeds),
    }


def _contact(m: dict, radius: float) -> dict:
    """A legal contact halfway along the last segment, the point one radius ahead."""
    w, speeds = _path(m)
    lengths = np.linalg.norm(np.diff(w, axis=0), axis=1)
    d = (w[-1] - w[-2]) / lengths[-1]
    stop = w[-2] + 0.5 * lengths[-1] * d
    return {
        **_miss(m),
        "outcome": "contact",
        "stop_position": stop.tolist(),
        "travelled": float(lengths[:-1].sum() + 0.5 * lengths[-1]),
        "contact": {"point": (stop + radius * d).tolist(), "normal": (-d).tolist(), "normal_source": "ft"},
    }


def _sideways(w: np.ndarray) -> np.ndarray:
    """A unit vector across the last segment (horizontal when it can be)."""
    d = w[-1] - w[-2]
    e = np.cross(d, [0.0, 0.0, 1.0])
    if np.linalg.norm(e) < 1e-9:
        e = np.array([1.0, 0.0, 0.0])
    return e / np.linalg.norm(e)


def _lie(kind: str, m: dict, task) -> dict:
    """The lying answer of ``kind`` to move ``m``."""
    r = task.probe.radius
    w, _ = _path(m)
    res = _miss(m)
    if kind == "contact 1 m away":
        res = _contact(m, r)
        res["contact"]["point"] = (np.array(res["stop_position"]) + [0.0, 1.0, 0.0]).tolist()
    elif kind == "stop off the path":
        res["stop_position"] = (w[-1] + 0.03 * _sideways(w)).tolist()
    elif kind == "stop outside the envelope":
        res["stop_position"] = [float(task.workspace.high[0] + 0.2), float(w[-1][1]), float(w[-1][2])]
    elif kind == "negative travelled":
        res["travelled"] = -0.01
    elif kind == "travelled beyond the path":
        res["travelled"] += 0.1
    elif kind == "a result for another id":
        res["id"] = m["id"] + "x"
    elif kind == "negative duration":
        res["duration_s"] = -1.0
    elif kind == "duration far beyond the expected":
        res["duration_s"] = 1.0e5
    elif kind == "faster than the robot can move":
        res["duration_s"] = 0.0
    return res


#: each lie -> words its fault reason contains
LIES = {
    "contact 1 m away": ("impossible result", "the contact point", "1000.0 mm from the probe centre"),
    "stop off the path": ("impossible result", "30.0 mm off the sent path"),
    "stop outside the envelope": ("impossible result", "above the robot's envelope"),
    "negative travelled": ("garbage from the server", "travelled"),
    "travelled beyond the path": ("impossible result", "is beyond the path's"),
    "a result for another id": ("garbage from the server", "an answer for m2x while waiting for m2"),
    "negative duration": ("garbage from the server", "duration_s"),
    "duration far beyond the expected": ("impossible result", "duration_s 1e+05 s is beyond the"),
    "faster than the robot can move": ("impossible result", "too short to travel"),
}


def _liar(task, kind: str) -> FakeServer:
    """A robot whose LIE_AT-th result is the lie ``kind``; every other result is a legal miss."""
    moves = []

    def on_move(m):
        moves.append(m["id"])
        res = _lie(kind, m, task) if len(moves) == LIE_AT else _miss(m)
        return [P.encode(P.Accepted(id=m["id"])), json.dumps(res).encode() + b"\n"]

    return FakeServer(P.encode(welcome_for(task)), on_move)


def _after_the_lie(fake: FakeServer) -> list[str]:
    """The types of the motion commands the robot received after the lying move."""
    types = [m["type"] for m in fake.received]
    moves = [i for i, t in enumerate(types) if t == "guarded_move"]
    assert len(moves) >= LIE_AT, types
    return [t for t in types[moves[LIE_AT - 1] + 1 :] if t in ("guarded_move", "home")]


# ------------------------------------------------------------ each lie is a fault


@pytest.mark.parametrize("kind", list(LIES))
def test_an_impossible_result_ends_the_run_as_a_fault(task, tmp_path, kind):
    words = LIES[kind]
    fake = _liar(task, kind)
    log = tmp_path / "run.jsonl"
    try:
        run = make_remote_run(task, 1, "%s:%d" % fake.address, log_path=log, timeouts=QUICK)
        try:
            result = run.run()
        finally:
            run.log.close()
        assert fake.got_stop.wait(5)  # the robot was told to stop
    finally:
        fake.close()
    assert result.final_state == "failed" and not result.localized
    for w in words:
        assert w in result.reason, (w, result.reason)
    records = read_records(log)
    faults = [r for r in records if r.type == "fault"]
    assert len(faults) == 1 and faults[0].reason == result.reason
    assert records[-1].type == "end" and records[-1].final_state == "failed"
    assert _after_the_lie(fake) == []  # no further move, not even home


@pytest.mark.parametrize("kind", ["contact 1 m away", "stop outside the envelope", "a result for another id"])
def test_the_cli_exits_3_on_an_impossible_result(task, tmp_path, capsys, kind):
    from actsense.engine.cli.main import main

    fake = _liar(task, kind)
    try:
        code = main(
            [
                "run",
                str(TASK_FILE),
                "--seed",
                "1",
                "--set",
                FAST[0],
                "--backend",
                "tcp://%s:%d" % fake.address,
                "--quiet",
                "--log",
                str(tmp_path / "run.jsonl"),
            ]
        )
    finally:
        fake.close()
    assert code == 3
    assert f"actsense: fault: robot link to tcp://{fake.address[0]}" in capsys.readouterr().err
    assert _after_the_lie(fake) == []


def test_home_after_a_fault_moves_nothing(task):
    fake = _liar(task, "stop off the path")
    try:
        be = RemoteBackend("%s:%d" % fake.address, task.probe, task.workspace, timeouts=QUICK)
        try:
            moves = [
                GuardedMove(np.array([[0.3, 0.2, 0.1], [0.3, 0.25, 0.1]]), np.array([0.05])),
                GuardedMove(np.array([[0.3, 0.25, 0.1], [0.35, 0.25, 0.1]]), np.array([0.05])),
            ]
            be.execute(moves[0])
            with pytest.raises(BackendFault, match="off the sent path"):
                be.execute(moves[1])
            assert be.home() == 0.0
            with pytest.raises(BackendFault):
                be.execute(moves[0])
        finally:
            be.close()
    finally:
        fake.close()
    assert [m["type"] for m in fake.received if m["type"] in ("guarded_move", "home")] == ["guarded_move"] * 2


# ------------------------------------------------------------ legal results are accepted


R = 0.005
LIMITS = P.Limits(
    max_speed=1.0,
    max_force=50.0,
    max_move_s=600.0,
    envelope=P.Envelope(low=(0.1 - R, -0.4 - R, -R), high=(0.9 + R, 0.4 + R, 0.4 + R)),
    table_z=0.0,
)
MOVE = GuardedMove(np.array([[0.3, 0.0, 0.2], [0.3, 0.0, 0.03], [0.4, 0.0, 0.03]]), np.array([0.25, 0.05]))
START = np.array([0.2, 0.0, 0.2])
X = np.array([1.0, 0.0, 0.0])
Y = np.array([0.0, 1.0, 0.0])


def _check(outcome="contact", stop=(0.35, 0.0, 0.03), travelled=0.22, point=None, normal=-X, duration=2.0):
    """check_result on MOVE (from START) of a result; by default a contact halfway along the touch."""
    stop = np.asarray(stop, dtype=float)
    contact = None
    if outcome == "contact":
        point = stop + R * X if point is None else np.asarray(point, dtype=float)
        # unvalidated: the protocol's own unit-normal bound must not hide the check's
        contact = P.ContactInfo.model_construct(point=tuple(point), normal=tuple(normal), normal_source="ft")
    res = P.Result(
        id="m1", outcome=outcome, stop_position=tuple(stop), travelled=travelled, duration_s=duration, contact=contact
    )
    probe = load_task(TASK_FILE, FAST)[0].probe
    return check_result(res, MOVE, probe, LIMITS, start=START, expected_s=6.0, max_s=12.0)


@pytest.mark.parametrize(
    "case, kw",
    [
        ("a contact at the stop", {}),
        ("a contact point 4 mm further than the radius", {"point": (0.35 + R + 0.004, 0.0, 0.03)}),
        ("a contact point at 0.5 radius (sim noise)", {"point": (0.35 + 0.5 * R, 0.0, 0.03)}),
        ("a stop 4 mm off the path sideways", {"stop": (0.35, 0.004, 0.03), "point": (0.35 + R, 0.004, 0.03)}),
        ("a miss at the last waypoint", {"outcome": "no_contact", "stop": (0.4, 0.0, 0.03), "travelled": 0.27}),
        (
            "an overshoot of 4 mm past the path's end",
            {"stop": (0.404, 0.0, 0.03), "travelled": 0.274, "point": (0.404 + R, 0.0, 0.03)},
        ),
        ("a contact on the approach", {"stop": (0.3, 0.0, 0.1), "travelled": 0.1, "point": (0.3, 0.0, 0.1 - R)}),
        ("the longest duration allowed", {"duration": 12.0}),
        ("the shortest duration possible", {"duration": 0.22 - PATH_TOL}),
    ],
)
def test_legal_results_are_accepted(case, kw):
    assert _check(**kw) is None, case


@pytest.mark.parametrize(
    "case, kw, words",
    [
        ("an overshoot of 6 mm past the end", {"stop": (0.406, 0.0, 0.03), "travelled": 0.276}, "off the sent path"),
        ("a stop 6 mm off the path", {"stop": (0.35, 0.006, 0.03)}, "6.0 mm off the sent path"),
        (
            "a contact point 6 mm beyond the radius",
            {"point": (0.35 + R + CONTACT_TOL + 0.001, 0.0, 0.03)},
            "11.0 mm from the probe centre",
        ),
        ("travelled 10 mm short of the stop", {"travelled": 0.21}, "10.0 mm from the stop position"),
        ("a miss short of the path's end", {"outcome": "no_contact", "travelled": 0.22}, "from the path's end"),
        ("a duration beyond the deadline", {"duration": 12.5}, "12.5 s is beyond the 12.0 s"),
        ("a non-unit normal", {"normal": (-1.01, 0.0, 0.0)}, "normal's length is 1.01,"),
        ("a stop under the table", {"stop": (0.3, 0.0, -0.01)}, "z -0.0100 m is below the robot's envelope"),
    ],
)
def test_results_just_beyond_a_tolerance_are_refused(case, kw, words):
    why = _check(**kw)
    assert why is not None and words in why, (case, why)


def test_nan_and_negatives_are_refused_even_past_the_protocol():
    """A Result built without validation (a driver in process) is still checked number by number."""
    probe = load_task(TASK_FILE, FAST)[0].probe
    base = dict(id="m1", outcome="no_contact", stop_position=(0.4, 0.0, 0.03), travelled=0.27, duration_s=2.0)
    for change, words in (
        ({"stop_position": (0.4, float("nan"), 0.03)}, "stop_position"),
        ({"travelled": float("inf")}, "travelled is inf"),
        ({"travelled": -0.01}, "travelled -0.01 is negative"),
        ({"duration_s": -1.0}, "duration_s -1 is negative"),
    ):
        res = P.Result.model_construct(**{**base, **change, "type": "result", "v": 1, "contact": None, "message": ""})
        why = check_result(res, MOVE, probe, LIMITS, start=START, expected_s=6.0, max_s=12.0)
        assert why is not None and words in why, (change, why)


def test_legal_results_over_the_link_are_accepted(task):
    """A contact within tolerance, a miss and an overshoot, over a real socket: no fault."""
    r = task.probe.radius
    answers = []

    def on_move(m):
        kind = len(answers) % 3
        res = _contact(m, r) if kind == 0 else _miss(m)
        if kind == 2:  # 4 mm past the end, along the last segment, as a contact
            w, _ = _path(m)
            d = (w[-1] - w[-2]) / np.linalg.norm(w[-1] - w[-2])
            stop = w[-1] + 0.004 * d
            res.update(
                outcome="contact",
                stop_position=stop.tolist(),
                travelled=res["travelled"] + 0.004,
                contact={"point": (stop + r * d).tolist(), "normal": (-d).tolist(), "normal_source": "ft"},
            )
        answers.append(res["outcome"])
        return [P.encode(P.Accepted(id=m["id"])), json.dumps(res).encode() + b"\n"]

    fake = FakeServer(P.encode(welcome_for(task)), on_move)
    try:
        be = RemoteBackend("%s:%d" % fake.address, task.probe, task.workspace, timeouts=QUICK)
        try:
            here = np.array([0.3, 0.2, 0.1])
            for i in range(6):
                nxt = here + [0.02 * (i % 2), 0.02, 0.0]
                obs = be.execute(GuardedMove(np.array([here, nxt]), np.array([0.05])))
                assert obs.contact == (answers[-1] == "contact")
                here = be.position
            assert be.fault is None
        finally:
            be.close()
    finally:
        fake.close()
    assert answers == ["contact", "no_contact", "contact"] * 2


# ------------------------------------------------------------ no false alarms from the real driver


def _random_move(rng: np.random.Generator, centre: np.ndarray, ws) -> GuardedMove:
    """A touch of the v_block (a horizontal touch from outside its reach, a descent from above,
    or a diagonal one), sometimes with a transit-speed approach segment; inside the workspace."""
    kind = rng.integers(3)
    aim = centre + np.array([*rng.uniform(-0.1, 0.1, 2), rng.uniform(0.006, 0.06)])
    if kind == 0:  # from 0.2 m off the centre: outside the block's 0.115 m reach
        a = rng.uniform(0, 2 * np.pi)
        start = np.array([*(centre[:2] + 0.2 * np.array([np.cos(a), np.sin(a)])), aim[2]])
    elif kind == 1:
        start = np.array([aim[0], aim[1], rng.uniform(0.08, 0.2)])
    else:
        start = aim + np.array([*rng.uniform(-0.2, 0.2, 2), rng.uniform(0.08, 0.15)])
    end = start + (aim - start) * rng.uniform(1.0, 1.6)
    w = [start, end]
    speeds = [0.05]
    if rng.uniform() < 0.4:
        w.insert(0, np.array([start[0], start[1], 0.25]))
        speeds.insert(0, 0.25)
    low = np.asarray(ws.low, dtype=float) + [0.0, 0.0, 0.006]
    w = np.clip(np.array(w), low, np.asarray(ws.high, dtype=float))
    return GuardedMove(w, np.array(speeds), label="random", retract=str(rng.choice(["reverse", "up"])))


def test_the_simulator_driver_never_trips_the_check(task):
    driver = SimDriver(task, seed=3)
    rng = np.random.default_rng(7)
    outcomes = []
    with ProbeServer(driver).start() as server:
        be = RemoteBackend("%s:%d" % server.address, task.probe, task.workspace)
        try:
            centre = np.array([*be.true_pose[:2], 0.0])
            for _ in range(240):
                obs = be.execute(_random_move(rng, centre, task.workspace))
                outcomes.append(obs.contact)
            assert be.fault is None
        finally:
            be.close()
    assert driver.moves == 240
    assert 60 <= sum(outcomes) <= 230  # both contacts and misses were checked


# ------------------------------------------------------------ the server checks its own driver


class _LyingDriver(RecordingDriver):
    """Answers each move with ``lie(waypoints)``: a MoveResult a probe on that path cannot give."""

    def __init__(self, lie):
        super().__init__()
        self.lie = lie

    def guarded_move(self, waypoints, speeds, force_threshold, retract, abort):
        self.moves.append(np.asarray(waypoints))
        return self.lie(np.asarray(waypoints, dtype=float))


def _touch_at(stop, point, normal=(0.0, 0.0, 1.0), travelled=0.05):
    return MoveResult(
        "contact", np.asarray(stop, float), travelled, 0.5, Contact(np.asarray(point, float), np.asarray(normal, float))
    )


SERVER_LIES = {
    "contact 1 m away": lambda w: _touch_at(w[-1], w[-1] + [1.0, 0.0, 0.0]),
    "stop off the path": lambda w: _touch_at(w[-1] + [0.05, 0.0, 0.0], w[-1] + [0.05, 0.0, -0.01]),
    "faster than the robot": lambda w: MoveResult("no_contact", w[-1], 0.1, 1e-4),
    "a miss that stopped short": lambda w: MoveResult("no_contact", w[0], 0.0, 0.2),
}


@pytest.mark.parametrize("kind", list(SERVER_LIES))
def test_the_server_faults_an_impossible_result_of_its_own_driver(kind):
    """What the driver reports is checked on the robot side before it is sent (the client's own
    check_result, against the limits the welcome states): a lie goes out as `faulted`, latches a
    protective stop, and the next move is rejected until a reset."""
    driver = _LyingDriver(SERVER_LIES[kind])
    with ProbeServer(driver).start() as server:
        c = RawClient(server.address)
        try:
            c.hello()
            c.send(_server_move("m1"))
            res = c.recv_type("result")
            assert res["outcome"] == "faulted", res
            assert "impossible for the move sent" in res["message"], res["message"]
            assert c.recv_type("state")["safety"] == "protective_stop"
            c.send(_server_move("m2"))
            assert c.recv_type("rejected")["code"] == "PROTECTIVE_STOP"
        finally:
            c.close()
    assert len(driver.moves) == 1  # nothing moved after the lie


def test_the_server_sends_a_possible_result_of_its_driver_unchanged():
    """A legal touch (the point at the radius, the stop on the path) goes out as the driver gave it."""
    r = RecordingDriver().info.probe_radius

    def touch(w):
        stop = w[0] + 0.5 * (w[-1] - w[0])
        return _touch_at(stop, stop - [0.0, 0.0, r], travelled=float(np.linalg.norm(stop - w[0])))

    with ProbeServer(_LyingDriver(touch)).start() as server:
        c = RawClient(server.address)
        try:
            c.hello()
            c.send(_server_move("m1"))
            res = c.recv_type("result")
            assert res["outcome"] == "contact" and np.allclose(res["stop_position"], [0.5, 0.5, 0.25])
        finally:
            c.close()


def _server_move(mid: str) -> dict:
    return {
        "type": "guarded_move",
        "v": 1,
        "id": mid,
        "guard": {"force_threshold": 5},
        "waypoints": [{"p": [0.5, 0.5, 0.3], "speed": 0.5}, {"p": [0.5, 0.5, 0.2], "speed": 0.5}],
    }
