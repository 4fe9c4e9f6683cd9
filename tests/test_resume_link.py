"""Resume over the robot link without repeating a move: the server keeps every result by run and id
(``move_results``, ``serve --journal``), a resumed run asks ``result_of`` for the move in flight,
and a simulated driver keeps (or rebuilds from its journal) the world of the run.

The server runs in a subprocess and is SIGKILLed while a move runs; a restarted server reads its
journal. ``--as-robot`` hides the sim driver's ``simulated`` capability: the engine then treats it
as a robot (wall clock, the logged observations replayed, nothing fast-forwarded)."""

from __future__ import annotations

import json
import signal
import socket
import subprocess
import sys
import threading
import time

import pytest

from actsense.engine.build.loader import load_task
from actsense.engine.link.drivers.sim import SimDriver
from actsense.engine.link.server import ProbeServer
from actsense.engine.run.compose import make_run
from actsense.engine.run.resume import load_for_resume
from actsense.engine.runlog.jsonl import read_records
from actsense.engine.wire import protocol as P
from conftest import ROOT, TASKS
from linkutil import RawClient, make_remote_run

SEED = 1
OVERRIDES = ["subtasks.S.particles=2000"]
CUT_AT = 4  # the server dies while move CUT_AT runs


@pytest.fixture(scope="module")
def task():
    return load_task(TASKS / "table2" / "v_block.yaml", OVERRIDES)[0]


@pytest.fixture(scope="module")
def reference(task):
    """The uninterrupted run (in process: a loopback run with the same seed observes the same)."""
    res = make_run(task, SEED).run()
    assert res.localized and res.actions > CUT_AT
    return res


def _serve(journal, *extra):
    cmd = [
        sys.executable,
        "-m",
        "actsense.engine.cli.main",
        "serve",
        "--driver",
        "sim",
        "--task",
        str(TASKS / "table2" / "v_block.yaml"),
        "--seed",
        str(SEED),
        "--listen",
        "127.0.0.1:0",
        "--journal",
        str(journal),
        "-v",
        *extra,
    ]
    proc = subprocess.Popen(cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, cwd=ROOT)
    lines = []
    deadline = time.monotonic() + 60
    for line in proc.stderr:
        lines.append(line)
        if "connect with --backend tcp://" in line:
            return proc, line.rsplit("tcp://", 1)[1].strip()
        if time.monotonic() > deadline:
            break
    proc.kill()
    proc.wait()
    raise AssertionError("".join(lines))


def _stop(proc):
    if proc.poll() is None:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    proc.stderr.close()


def _journal(path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _kill_during(proc, move_no: int, killed: threading.Event) -> threading.Thread:
    """SIGKILL the server 0.2 s after it accepted move ``move_no`` (which runs ~1 s of wall time)."""

    def watch():
        for line in proc.stderr:
            if line.rstrip().endswith(f": accepted m{move_no}"):
                time.sleep(0.2)
                proc.send_signal(signal.SIGKILL)
                killed.set()
                return

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    return t


def _cut_and_resume(task, tmp_path, *extra):
    """Run against a server that is SIGKILLed mid-move, restart it on its journal, resume."""
    journal = tmp_path / "moves.jsonl"
    proc, addr = _serve(journal, "--realtime", "0.3", *extra)
    killed = threading.Event()
    try:
        watcher = _kill_during(proc, CUT_AT, killed)
        run = make_remote_run(task, SEED, addr, log_path=tmp_path / "cut.jsonl")
        cut = run.run()
        run.log.close()
        watcher.join(timeout=30)
    finally:
        _stop(proc)
    assert killed.is_set() and cut.final_state == "failed"
    before = _journal(journal)
    assert [e["id"].split(".")[0] for e in before if e["kind"] == "move"] == [f"m{i}" for i in range(1, CUT_AT)]
    fault = [r for r in read_records(tmp_path / "cut.jsonl") if r.type == "fault"]
    assert len(fault) == 1 and fault[0].i == CUT_AT and f"move m{CUT_AT} " in fault[0].reason  # the id in flight

    proc, addr = _serve(journal, *extra)  # restarted: it reads its journal back
    try:
        recording, seed, _ = load_for_resume(tmp_path / "cut.jsonl", task, None)
        run = make_remote_run(task, seed, addr, log_path=tmp_path / "resumed.jsonl", resume=recording)
        res = run.run()
        run.log.close()
    finally:
        _stop(proc)
    entries = _journal(journal)
    moves = [e for e in entries if e["kind"] == "move"]
    ids = [e["id"] for e in entries]
    assert len(ids) == len(set(ids)), "a move id ran twice"
    assert len({e["run"] for e in moves}) == 1  # one run through both servers
    assert [int(e["id"].split(".")[0][1:]) for e in moves] == list(range(1, res.actions + 1))
    return res, entries


def test_sigkilled_simulated_server_resumes_to_the_uninterrupted_estimate(task, reference, tmp_path):
    res, entries = _cut_and_resume(task, tmp_path)
    assert res.localized and res.estimate == reference.estimate and res.actions == reference.actions
    replayed = [r.replayed for r in read_records(tmp_path / "resumed.jsonl") if r.type == "executed"]
    assert replayed == [True] * (CUT_AT - 1) + [False] * (reference.actions - CUT_AT + 1)


@pytest.mark.slow
def test_sigkilled_robot_server_never_runs_a_move_twice(task, tmp_path):
    res, entries = _cut_and_resume(task, tmp_path, "--as-robot")
    assert res.final_state in ("localized", "failed") and res.actions >= CUT_AT
    start = next(r for r in read_records(tmp_path / "resumed.jsonl") if r.type == "start")
    assert "simulated" not in start.backend.settings["welcome"]["capabilities"]


class _ResultEater:
    """A TCP proxy to ``target`` that forwards both ways until the server's ``result`` for move
    ``move_no`` (or its ``accepted``, with ``at="accepted"``): it swallows that line and drops both
    connections (the robot ran the move, or is running it, and the client never hears of it)."""

    def __init__(self, target: tuple[str, int], move_no: int, at: str = "result") -> None:
        self.at = at
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.sock.settimeout(10)
        self.address = "%s:%d" % self.sock.getsockname()[:2]
        self.target, self.move_no = target, move_no
        self.ate: str | None = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        client, _ = self.sock.accept()
        server = socket.create_connection(self.target, timeout=10)
        up = threading.Thread(target=self._pipe, args=(client, server), daemon=True)
        up.start()
        reader = P.LineReader(server)
        try:
            while (line := reader.readline()) is not None:
                msg = json.loads(line) if line.strip() else {}
                if msg.get("type") == self.at and msg["id"] == f"m{self.move_no}":
                    self.ate = msg["id"]
                    break
                client.sendall(line + b"\n")
        except OSError:
            pass
        for s in (client, server):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()
        up.join(timeout=10)

    @staticmethod
    def _pipe(src, dst):
        try:
            while chunk := src.recv(65536):
                dst.sendall(chunk)
        except OSError:
            pass

    def close(self):
        self.sock.close()
        self.thread.join(timeout=10)


def test_resumed_run_takes_the_in_flight_result_instead_of_sending_the_move_again(task, reference, tmp_path):
    driver = SimDriver(task, seed=SEED)
    with ProbeServer(driver, "127.0.0.1", 0).start() as server:
        proxy = _ResultEater(server.address, CUT_AT)
        try:
            run = make_remote_run(task, SEED, proxy.address, log_path=tmp_path / "cut.jsonl")
            cut = run.run()
            run.log.close()
        finally:
            proxy.close()
        assert cut.final_state == "failed" and proxy.ate is not None
        assert server.stats.moves == CUT_AT  # move CUT_AT ran on the robot; its result was lost
        fault = next(r for r in read_records(tmp_path / "cut.jsonl") if r.type == "fault")
        assert proxy.ate in fault.reason
        recording, seed, _ = load_for_resume(tmp_path / "cut.jsonl", task, None)
        run = make_remote_run(
            task, seed, "%s:%d" % server.address, log_path=tmp_path / "resumed.jsonl", resume=recording
        )
        res = run.run()
        run.log.close()
        assert server.stats.moves == reference.actions  # no move sent twice: the prefix nor the one in flight
    assert res.localized and res.estimate == reference.estimate and res.actions == reference.actions
    executed = [r for r in read_records(tmp_path / "resumed.jsonl") if r.type == "executed"]
    assert [r.replayed for r in executed][:CUT_AT] == [True] * (CUT_AT - 1) + [False]


def test_result_of_answers_the_stored_result_or_unknown_and_a_run_never_reruns_an_id(task):
    with ProbeServer(SimDriver(task, seed=SEED), "127.0.0.1", 0).start() as server:
        c = RawClient(server.address)
        try:
            c.send({"type": "hello", "v": 1, "client": "t", "session": "s", "run": "R1"})
            assert "move_results" in c.recv_type("welcome")["capabilities"]
            c.send({"type": "result_of", "v": 1, "id": "m1.R1"})
            assert c.recv_type("unknown", "result") == {"v": 1, "type": "unknown", "id": "m1.R1"}
            p = [float(v) for v in task.workspace.high]
            move = {
                "type": "guarded_move",
                "v": 1,
                "id": "m1.R1",
                "guard": {"force_threshold": 5.0},
                "waypoints": [{"p": p, "speed": 0.1}, {"p": [p[0] - 0.05, p[1], p[2]], "speed": 0.05}],
            }
            c.send(move)
            assert c.recv_type("accepted")["id"] == "m1.R1"
            first = c.recv_type("result")
            c.send({"type": "bye", "v": 1})
        finally:
            c.close()
        time.sleep(0.1)
        c = RawClient(server.address)
        try:
            c.send({"type": "hello", "v": 1, "client": "t", "session": "s2", "run": "R1"})
            c.recv_type("welcome")
            c.send({"type": "result_of", "v": 1, "id": "m1.R1"})
            assert c.recv_type("result", "unknown") == first  # the stored result, in a later session
            c.send(move)
            assert c.recv_type("rejected")["code"] == "DUPLICATE_ID"  # never run twice
        finally:
            c.close()
        assert server.stats.moves == 1


def test_a_journal_survives_a_torn_last_line(task, tmp_path):
    journal = tmp_path / "j.jsonl"
    with ProbeServer(SimDriver(task, seed=SEED), "127.0.0.1", 0, journal=journal) as server:
        server.moves.add(
            "R",
            "m1.R",
            "move",
            {"x": 1},
            P.Result(id="m1.R", outcome="no_contact", stop_position=(0.4, 0.0, 0.1), travelled=0.1, duration_s=1.0),
        )
    journal.write_text(journal.read_text() + '{"run": "R", "id": "m2.R", "ki')  # killed mid-write
    with ProbeServer(SimDriver(task, seed=SEED), "127.0.0.1", 0, journal=journal) as server:
        assert server.moves.result_of("R", "m1.R").outcome == "no_contact"
        assert server.moves.result_of("R", "m2.R") is None
        assert server.moves.result_of(None, "m1.R") is None  # results are kept per run


def test_a_move_cut_short_by_the_dropped_link_is_sent_again_under_a_retry_id(task, tmp_path):
    """The link drops while move CUT_AT runs: the server stops it (``aborted``, stored); the resumed
    run learns it from ``result_of`` and sends the move again as ``mN.r1``, never under its old id."""
    driver = SimDriver(task, seed=SEED, realtime=0.3)
    with ProbeServer(driver, "127.0.0.1", 0).start() as server:
        proxy = _ResultEater(server.address, CUT_AT, at="accepted")
        try:
            run = make_remote_run(task, SEED, proxy.address, log_path=tmp_path / "cut.jsonl")
            cut = run.run()
            run.log.close()
        finally:
            proxy.close()
        assert cut.final_state == "failed"
        deadline = time.monotonic() + 10
        while server.moves.moves() == [] or len(server.moves.moves()) < CUT_AT:
            assert time.monotonic() < deadline, "the server never ended the cut move"
            time.sleep(0.05)
        driver.realtime = 0.0
        recording, seed, _ = load_for_resume(tmp_path / "cut.jsonl", task, None)
        run = make_remote_run(
            task, seed, "%s:%d" % server.address, log_path=tmp_path / "resumed.jsonl", resume=recording
        )
        res = run.run()
        run.log.close()
        entries = [e for e in server.moves.moves() if e["kind"] == "move"]
    ids = [e["id"] for e in entries]
    assert ids[CUT_AT - 1 : CUT_AT + 1] == [f"m{CUT_AT}", f"m{CUT_AT}.r1"] and len(ids) == len(set(ids))
    assert entries[CUT_AT - 1]["result"]["outcome"] == "aborted"
    assert res.actions >= CUT_AT and res.final_state in ("localized", "failed")


def test_a_result_the_journal_cannot_keep_latches_a_protective_stop(task, monkeypatch):
    with ProbeServer(SimDriver(task, seed=SEED), "127.0.0.1", 0).start() as server:

        def disk_full(*args):
            raise OSError(28, "No space left on device")

        monkeypatch.setattr(server.moves, "add", disk_full)
        c = RawClient(server.address)
        try:
            c.send({"type": "hello", "v": 1, "client": "t", "session": "s", "run": "R"})
            c.recv_type("welcome")
            p = [float(v) for v in task.workspace.high]
            move = {
                "type": "guarded_move",
                "v": 1,
                "id": "m1",
                "guard": {"force_threshold": 5.0},
                "waypoints": [{"p": p, "speed": 0.1}, {"p": [p[0] - 0.05, p[1], p[2]], "speed": 0.05}],
            }
            c.send(move)
            assert c.recv_type("result")["id"] == "m1"  # the robot moved: the client still hears of it
            assert c.recv_type("state")["safety"] == "protective_stop"
            c.send({**move, "id": "m2"})
            assert c.recv_type("rejected")["code"] == "PROTECTIVE_STOP"
        finally:
            c.close()


def test_a_server_older_than_hello_run_gets_a_hello_without_it_and_is_fast_forwarded(task):
    """A server that refuses ``hello.run`` as an unknown field (it predates ``move_results``): the
    client connects once more without it, and resumes through such a simulator by fast-forwarding."""
    from actsense.engine.backends.remote import RemoteBackend
    from linkutil import welcome_for

    sock = socket.create_server(("127.0.0.1", 0))
    sock.settimeout(10)
    hellos = []

    def old_server():
        for _ in range(2):
            conn, _ = sock.accept()
            with conn:
                hello = json.loads(P.LineReader(conn).readline())
                hellos.append(hello)
                if "run" in hello:
                    conn.sendall(
                        P.encode(
                            P.ErrorMsg(
                                code="BAD_MESSAGE", message="bad 'hello' message: run: Extra inputs are not permitted"
                            )
                        )
                    )
                    continue
                conn.sendall(P.encode(welcome_for(task)))
                reader = P.LineReader(conn)
                while (line := reader.readline()) is not None and json.loads(line)["type"] != "bye":
                    pass

    t = threading.Thread(target=old_server, daemon=True)
    t.start()
    backend = RemoteBackend("%s:%d" % sock.getsockname()[:2], task.probe, task.workspace)
    try:
        assert backend.capabilities == {"simulated", "fast_forward"}
    finally:
        backend.close()
        t.join(timeout=10)
        sock.close()
    assert "run" in hellos[0] and "run" not in hellos[1]


def test_a_simulated_server_restarted_without_its_journal_is_fast_forwarded(task, reference, tmp_path):
    """The server lost the run (a new process, no journal): it has no result for the last logged
    move, so its world is the seed's; the resumed run replays the logged moves through it, under ids
    this server never ran, and ends as the uninterrupted run."""

    def drop_link(run, rec):
        if rec.i == CUT_AT - 1:
            run.backend.close()

    with ProbeServer(SimDriver(task, seed=SEED), "127.0.0.1", 0).start() as server:
        run = make_remote_run(
            task, SEED, "%s:%d" % server.address, log_path=tmp_path / "cut.jsonl", on_action=drop_link
        )
        cut = run.run()
        run.log.close()
    assert cut.final_state == "failed"
    with ProbeServer(SimDriver(task, seed=SEED), "127.0.0.1", 0).start() as server:
        recording, seed, _ = load_for_resume(tmp_path / "cut.jsonl", task, None)
        run = make_remote_run(
            task, seed, "%s:%d" % server.address, log_path=tmp_path / "resumed.jsonl", resume=recording
        )
        res = run.run()
        run.log.close()
        ids = [e["id"] for e in server.moves.moves() if e["kind"] == "move"]
    assert res.localized and res.estimate == reference.estimate and res.actions == reference.actions
    assert ids == [f"m{i}" for i in range(1, reference.actions + 1)]
