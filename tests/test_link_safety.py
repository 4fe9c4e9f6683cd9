"""The server's envelope check: 10,000 raw moves over a real socket, against a dense-sampling reference."""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from actsense.engine.link.safety import Watchdog, check_move
from actsense.engine.link.server import ProbeServer
from linkutil import RawClient, RecordingDriver

LOW, HIGH, TABLE, R = np.array([0.0, 0.0, 0.0]), np.array([1.0, 1.0, 0.5]), 0.1, 0.01


def _sphere_dirs(rng, n=24):
    axes = np.vstack([np.eye(3), -np.eye(3)])
    d = rng.normal(size=(n, 3))
    return np.vstack([axes, d / np.linalg.norm(d, axis=1, keepdims=True)])


def reference_safe(waypoints: np.ndarray, dirs: np.ndarray, samples: int = 65) -> bool:
    """Independent check: sample each segment densely and each sampled sphere on its surface;
    every sample point inside the envelope box and at or above the table."""
    t = np.linspace(0.0, 1.0, samples)[:, None]
    for a, b in zip(waypoints[:-1], waypoints[1:]):
        centres = a + t * (b - a)
        pts = (centres[:, None, :] + R * dirs[None]).reshape(-1, 3)
        if np.any(pts < LOW - 1e-9) or np.any(pts > HIGH + 1e-9) or np.any(pts[:, 2] < TABLE - 1e-9):
            return False
    return True


def _moves(rng, n):
    """Moves of 2-4 waypoints in and around the envelope; a third with points hugging a face."""
    out = []
    for i in range(n):
        k = int(rng.integers(2, 5))
        pts = rng.uniform(LOW - 0.05, HIGH + 0.05, size=(k, 3))
        pts[:, 2] = rng.uniform(TABLE - 0.03, HIGH[2] + 0.05, size=k)
        if i % 3 == 0:  # near a boundary: within +-2 r of a face of the allowed box
            j, axis = int(rng.integers(k)), int(rng.integers(3))
            face = rng.choice([LOW[axis] + R, HIGH[axis] - R] if axis < 2 else [TABLE + R, HIGH[2] - R])
            pts[j, axis] = face + rng.uniform(-2 * R, 2 * R)
        if i % 5 == 0:  # a move fully inside
            pts = rng.uniform([R, R, TABLE + R], HIGH - R, size=(k, 3))
        out.append(pts)
    return out


@pytest.mark.slow
def test_ten_thousand_raw_moves_every_unsafe_one_rejected_no_safe_one(capsys):
    rng = np.random.default_rng(2024)
    dirs = _sphere_dirs(rng)
    moves = _moves(rng, 10_000)
    driver = RecordingDriver(LOW, HIGH, TABLE, R)
    counts = {"safe_accepted": 0, "safe_rejected": 0, "unsafe_rejected": 0, "unsafe_accepted": 0}
    with ProbeServer(driver, heartbeat_s=0.5, watchdog_s=5.0).start() as server:
        c = RawClient(server.address)
        try:
            assert c.hello()["type"] == "welcome"
            assert c.recv()["type"] == "state"
            for i, w in enumerate(moves):
                c.send(
                    json.dumps(
                        {
                            "type": "guarded_move",
                            "v": 1,
                            "id": f"m{i}",
                            "guard": {"force_threshold": 5},
                            "waypoints": [{"p": p.tolist(), "speed": 0.5} for p in w],
                        }
                    )
                )
                ans = c.recv_type("accepted", "rejected")
                if ans["type"] == "accepted":
                    assert c.recv_type("result")["id"] == f"m{i}"
                else:
                    assert ans["code"] in ("OUTSIDE_ENVELOPE", "BELOW_TABLE"), ans
                safe = reference_safe(w, dirs)
                key = ("safe_" if safe else "unsafe_") + ("accepted" if ans["type"] == "accepted" else "rejected")
                counts[key] += 1
            c.send({"type": "bye", "v": 1})
        finally:
            c.close()
    with capsys.disabled():
        print(f"\n[link safety] 10,000 raw moves: {counts}")
    assert counts["unsafe_accepted"] == 0 and counts["safe_rejected"] == 0
    assert counts["safe_accepted"] > 2000 and counts["unsafe_rejected"] > 2000  # both sides well exercised
    assert len(driver.moves) == counts["safe_accepted"]  # the driver saw exactly the accepted moves


def _limits(max_move_s=10.0):
    from actsense.engine.link.drivers.base import DriverLimits

    return DriverLimits(0.5, 20.0, max_move_s, LOW, HIGH, TABLE)


@pytest.mark.parametrize(
    "speeds, force, code",
    [
        ([0.5, 0.6], 5.0, "SPEED_LIMIT"),
        ([0.5, 0.0], 5.0, "SPEED_LIMIT"),
        ([0.5, 0.5], 25.0, "FORCE_LIMIT"),
        ([0.5, 0.5], 0.0, "FORCE_LIMIT"),
        ([0.5, 0.01], 5.0, "DURATION_LIMIT"),  # 0.8 m at 1 cm/s = 80 s
    ],
)
def test_speed_force_duration_limits(speeds, force, code):
    w = np.array([[0.1, 0.5, 0.3], [0.9, 0.5, 0.3]])
    assert check_move(w, np.array(speeds), force, _limits(), R).code == code
    assert check_move(w, np.array([0.5, 0.5]), 5.0, _limits(), R) is None


def test_the_transit_from_the_current_position_is_checked():
    w = np.array([[0.5, 0.5, 0.3], [0.5, 0.5, 0.2]])
    s = np.array([0.5, 0.5])
    assert check_move(w, s, 5.0, _limits(), R, position=np.array([0.5, 0.5, 0.4])) is None
    v = check_move(w, s, 5.0, _limits(), R, position=np.array([1.2, 0.5, 0.4]))
    assert v.code == "OUTSIDE_ENVELOPE" and "current position" in v.message and " x " in v.message


def test_watchdog_fires_once_when_not_kicked_and_never_when_kicked():
    fired = threading.Event()
    dog = Watchdog(fired.set)
    try:
        dog.arm(0.2)
        for _ in range(5):
            time.sleep(0.05)
            dog.kick()
        assert not fired.is_set()
        assert fired.wait(2.0) and dog.expired == 1
        dog.disarm()
    finally:
        dog.close()
