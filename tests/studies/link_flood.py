"""The robot link under a flood, on loopback: does a good client still get in and localize?

    python tests/studies/link_flood.py [--connections 2000] [--slowloris 300] [--garbage 10000]
                                       [--nofile 256] [--task tasks/table2/v_block.yaml] [--seed 1]

Starts `actsense serve --driver sim --task TASK --seed N --listen 127.0.0.1:0` in a subprocess
whose file limit is ``--nofile``, and runs the same localization over it twice with `actsense run
TASK --seed N --backend tcp://HOST:PORT`: once unloaded, once while, from this process,

- ``--connections`` connections are opened at once and never say a word,
- ``--slowloris`` connections trickle one byte a second before `hello` (each dropped one
  reconnects, at most ``--rounds`` times, until the loaded run ends),
- ``--garbage`` lines of garbage arrive, ten per connection, from four threads.

Prints the time from connect to `welcome` of a probe client during the burst and after the run,
both runs' results (the same seed: the same touches and estimate, unless the flood disturbed the
session), what each attack got back, and the server's threads and open fds before, during
(the highest) and after. Every socket is on 127.0.0.1; every loop is bounded; it stops by itself.
Not a unit test: it prints figures.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import selectors
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent.parent
GARBAGE = b"%%% not a message %%%\n"
HELLO = b'{"type":"hello","v":1,"client":"link_flood probe","session":"probe"}\n'
LIMIT_S = 300.0  # s: the whole study ends by then, whatever happens


def proc_counts(pid: int) -> tuple[int, int]:
    """(threads, open fds) of ``pid``, from /proc."""
    status = Path(f"/proc/{pid}/status").read_text()
    return int(re.search(r"^Threads:\s+(\d+)", status, re.M).group(1)), len(os.listdir(f"/proc/{pid}/fd"))


def proc_cpu_s(pid: int) -> float:
    """User + system CPU seconds ``pid`` has used, from /proc."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Sampler(threading.Thread):
    """Reads the server's (threads, fds) every 50 ms while ``on`` is set."""

    def __init__(self, pid: int) -> None:
        super().__init__(daemon=True)
        self.pid = pid
        self.on = threading.Event()
        self.done = threading.Event()
        self.samples: list[tuple[int, int]] = []

    def run(self) -> None:
        while not self.done.wait(0.05):
            if self.on.is_set():
                self.samples.append(proc_counts(self.pid))

    def peak(self) -> tuple[int, int]:
        return max(s[0] for s in self.samples), max(s[1] for s in self.samples)


def first_code(data: bytes) -> str:
    """The error code of the server's first line, or 'closed' (nothing, or not an error)."""
    if b"\n" not in data:
        return "closed"
    try:
        msg = json.loads(data.split(b"\n", 1)[0])
    except ValueError:
        return "unparsable"
    return msg.get("code", msg.get("type", "?"))


# ---------------------------------------------------------------- the server


def start_server(task: str, seed: int, nofile: int) -> tuple[subprocess.Popen, tuple[str, int], list[str]]:
    def limit():
        resource.setrlimit(resource.RLIMIT_NOFILE, (nofile, nofile))

    cmd = [sys.executable, "-m", "actsense.engine.cli.main", "serve", "--driver", "sim", "--task", task]
    cmd += ["--seed", str(seed), "--listen", "127.0.0.1:0"]
    proc = subprocess.Popen(
        cmd, stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True, cwd=ROOT, preexec_fn=limit
    )
    lines: list[str] = []
    for line in proc.stderr:
        lines.append(line)
        if "connect with --backend tcp://" in line:
            host, port = line.rsplit("tcp://", 1)[1].strip().rsplit(":", 1)
            threading.Thread(target=lambda: lines.extend(proc.stderr), daemon=True).start()
            return proc, (host, int(port)), lines
    proc.kill()
    raise SystemExit("the server did not start:\n" + "".join(lines))


def run_localization(task: str, seed: int, address, log: Path) -> tuple[dict, float]:
    cmd = [sys.executable, "-m", "actsense.engine.cli.main", "run", task, "--seed", str(seed)]
    cmd += ["--backend", f"tcp://{address[0]}:{address[1]}", "--json", "--quiet", "--log", str(log)]
    t0 = time.monotonic()
    out = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT, timeout=LIMIT_S)
    wall = time.monotonic() - t0
    if out.returncode not in (0, 1) or not out.stdout.strip():
        return {"error": out.stderr.strip().splitlines()[-1:] or [f"exit {out.returncode}"]}, wall
    return json.loads(out.stdout), wall


def time_to_welcome(address) -> tuple[float | None, str]:
    """s from connect to welcome of a client that says hello at once (then bye), and what it got."""
    t0 = time.monotonic()
    try:
        with socket.create_connection(address, timeout=10.0) as s:
            s.sendall(HELLO)
            f = s.makefile("rb")
            msg = json.loads(f.readline())
            t = time.monotonic() - t0
            s.sendall(b'{"type":"bye","v":1}\n')
            return (t, "welcome") if msg["type"] == "welcome" else (None, f"{msg['type']} {msg.get('code')}")
    except (OSError, ValueError) as exc:
        return None, f"{type(exc).__name__}: {exc}"


# ---------------------------------------------------------------- the attacks


class Flood(threading.Thread):
    """``n`` connections opened at once, silent; records what the server did to each."""

    def __init__(self, address, n: int, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.address, self.n, self.stop = address, n, stop
        self.outcomes: Counter = Counter()
        self.opened = 0
        self.open_s = 0.0

    def run(self) -> None:
        sel = selectors.DefaultSelector()
        t0 = time.monotonic()
        for _ in range(self.n):
            s = socket.socket()
            s.setblocking(False)
            s.connect_ex(self.address)
            sel.register(s, selectors.EVENT_READ)
            self.opened += 1
        self.open_s = time.monotonic() - t0
        deadline = time.monotonic() + LIMIT_S
        while sel.get_map() and not self.stop.is_set() and time.monotonic() < deadline:
            for key, _ in sel.select(0.2):
                self.outcomes[_read_end(key.fileobj)] += 1
                sel.unregister(key.fileobj)
                key.fileobj.close()
        for key in list(sel.get_map().values()):
            self.outcomes["still open at the end"] += 1
            key.fileobj.close()
        sel.close()


def _read_end(s: socket.socket) -> str:
    try:
        data = s.recv(4096)
    except OSError as exc:
        return type(exc).__name__
    return first_code(data)


class Slowloris(threading.Thread):
    """``n`` connections sending one byte a second before hello; a dropped one reconnects (at
    most ``rounds`` times each) until ``stop``. Records how long the server let each one live."""

    def __init__(self, address, n: int, rounds: int, stop: threading.Event) -> None:
        super().__init__(daemon=True)
        self.address, self.n, self.rounds, self.stop = address, n, rounds, stop
        self.outcomes: Counter = Counter()
        self.lived: list[float] = []
        self.connections = 0
        self.ran_s = 0.0

    def _open(self, sel) -> None:
        s = socket.socket()
        s.setblocking(False)
        s.connect_ex(self.address)
        sel.register(s, selectors.EVENT_READ, time.monotonic())
        self.connections += 1

    def run(self) -> None:
        sel = selectors.DefaultSelector()
        for _ in range(self.n):
            self._open(sel)
        budget = self.n * self.rounds
        t0 = time.monotonic()
        next_byte = t0 + 1.0
        deadline = time.monotonic() + LIMIT_S
        while not self.stop.is_set() and time.monotonic() < deadline:
            for key, _ in sel.select(0.1):
                self._dropped(sel, key)
                if self.connections < budget and not self.stop.is_set():
                    self._open(sel)
            if time.monotonic() >= next_byte:
                next_byte += 1.0
                for key in list(sel.get_map().values()):
                    try:
                        key.fileobj.send(b" ")
                    except OSError:
                        pass
            if not sel.get_map():
                break  # every reconnection used up
        self.ran_s = time.monotonic() - t0
        for key in list(sel.get_map().values()):
            self.outcomes["still open at the end"] += 1
            key.fileobj.close()
        sel.close()

    def _dropped(self, sel, key) -> None:
        self.outcomes[_read_end(key.fileobj)] += 1
        self.lived.append(time.monotonic() - key.data)
        sel.unregister(key.fileobj)
        key.fileobj.close()


class Garbage:
    """``lines`` garbage lines, ten per connection, from four threads."""

    def __init__(self, address, lines: int) -> None:
        self.address = address
        self.left = lines // 10
        self.lock = threading.Lock()
        self.outcomes: Counter = Counter()
        self.threads = [threading.Thread(target=self._run, daemon=True) for _ in range(4)]
        self.sent = 0
        self.elapsed = 0.0

    def start(self) -> None:
        self.t0 = time.monotonic()
        for t in self.threads:
            t.start()

    def join(self) -> None:
        for t in self.threads:
            t.join(LIMIT_S)

    def _run(self) -> None:
        while True:
            with self.lock:
                if self.left <= 0:
                    self.elapsed = time.monotonic() - self.t0
                    return
                self.left -= 1
            outcome = self._one()
            with self.lock:
                self.outcomes[outcome] += 1

    def _one(self) -> str:
        try:
            with socket.create_connection(self.address, timeout=10.0) as s:
                s.sendall(GARBAGE * 10)
                with self.lock:
                    self.sent += 10
                s.settimeout(10.0)
                return _read_end(s)
        except OSError as exc:
            return type(exc).__name__


# ---------------------------------------------------------------- the study


def summary(result: dict) -> str:
    if "error" in result:
        return f"error: {result['error']}"
    est = ", ".join(f"{k} {v:.4f}" for k, v in (result.get("estimate") or {}).items())
    err = result.get("target_error_m")
    err_text = "n/a" if err is None else f"{err * 1000:.3f} mm"
    return (
        f"{'localized' if result.get('localized') else result.get('final_state')}, {result.get('actions')} actions, "
        f"{result.get('contacts')} contacts, estimate [{est}], target error {err_text}"
    )


def attack(address, args, sampler: Sampler) -> dict:
    stop = threading.Event()
    flood = Flood(address, args.connections, stop)
    slow = Slowloris(address, args.slowloris, args.rounds, stop)
    garbage = Garbage(address, args.garbage)
    sampler.on.set()
    t0 = time.monotonic()
    flood.start()
    slow.start()
    garbage.start()
    time.sleep(0.3)
    probe_burst = time_to_welcome(address)
    loaded, loaded_wall = run_localization(args.task, args.seed, address, args.logs / "loaded.jsonl")
    probe_after = time_to_welcome(address)
    stop.set()
    garbage.join()
    flood.join(LIMIT_S)
    slow.join(LIMIT_S)
    return {
        "flood": flood,
        "slow": slow,
        "garbage": garbage,
        "probes": (probe_burst, probe_after),
        "loaded": (loaded, loaded_wall),
        "attack_s": time.monotonic() - t0,
    }


def report(args, base, got, counts) -> None:
    flood, slow, garbage = got["flood"], got["slow"], got["garbage"]
    print(f"link flood: {args.task} seed {args.seed}, server file limit {args.nofile}, all on 127.0.0.1")
    print(f"  unloaded run       {summary(base[0])}; {base[1]:.2f} s wall")
    print(f"  loaded run         {summary(got['loaded'][0])}; {got['loaded'][1]:.2f} s wall")
    same = all(base[0].get(k) == got["loaded"][0].get(k) for k in ("estimate", "actions", "contacts", "localized"))
    print(f"  same result        {'yes' if same else 'NO'} (estimate, actions, contacts, localized)")
    for label, (t, what) in zip(("during the burst", "after the run"), got["probes"]):
        print(f"  time to welcome    {label}: " + (f"{t * 1000:.1f} ms" if t is not None else f"none ({what})"))
    print(f"  flood              {flood.opened} connections opened in {flood.open_s:.2f} s: {dict(flood.outcomes)}")
    lived = sorted(slow.lived)
    longest = f"{lived[-1]:.2f}" if lived else "-"
    print(
        f"  slowloris          {slow.connections} connections ({args.slowloris} at once, reconnecting): "
        f"{dict(slow.outcomes)}; longest life {longest} s; for {slow.ran_s:.1f} s"
    )
    print(
        f"  garbage            {garbage.sent} lines on {sum(garbage.outcomes.values())} connections "
        f"in {garbage.elapsed:.2f} s: {dict(garbage.outcomes)}"
    )
    print(
        f"  attack             {got['attack_s']:.1f} s in all; server CPU {got['server_cpu_s']:.1f} s (front door + session)"
    )
    (t_b, f_b), (t_d, f_d), (t_a, f_a) = counts
    print(f"  server threads     before {t_b}, during (peak) {t_d}, after {t_a}")
    print(f"  server open fds    before {f_b}, during (peak) {f_d}, after {f_a}")


def settled(pid: int, timeout: float = 15.0) -> tuple[int, int]:
    """The server's counts once two readings 0.5 s apart agree."""
    last, deadline = proc_counts(pid), time.monotonic() + timeout
    while time.monotonic() < deadline:
        time.sleep(0.5)
        now = proc_counts(pid)
        if now == last:
            return now
        last = now
    return last


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="tasks/table2/v_block.yaml")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--nofile", type=int, default=256, help="the server process's file limit (default 256)")
    ap.add_argument("--connections", type=int, default=2000, help="silent connections opened at once")
    ap.add_argument("--slowloris", type=int, default=300, help="connections trickling bytes before hello")
    ap.add_argument("--rounds", type=int, default=40, help="times each slowloris connection may reconnect")
    ap.add_argument("--garbage", type=int, default=10_000, help="garbage lines, ten per connection")
    args = ap.parse_args(argv)
    tmp = tempfile.TemporaryDirectory(prefix="link_flood-")
    args.logs = Path(tmp.name)  # the runs' logs: thrown away with it
    _, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    need = args.connections + args.slowloris + 256
    if hard != resource.RLIM_INFINITY and hard < need:
        raise SystemExit(f"this process needs {need} file descriptors; its hard limit is {hard}")
    resource.setrlimit(resource.RLIMIT_NOFILE, (need if hard == resource.RLIM_INFINITY else hard, hard))
    proc, address, server_log = start_server(args.task, args.seed, args.nofile)
    sampler = Sampler(proc.pid)
    sampler.start()
    try:
        base = run_localization(args.task, args.seed, address, args.logs / "unloaded.jsonl")
        before = settled(proc.pid)
        cpu0 = proc_cpu_s(proc.pid)
        got = attack(address, args, sampler)
        got["server_cpu_s"] = proc_cpu_s(proc.pid) - cpu0
        sampler.on.clear()
        after = settled(proc.pid)
        report(args, base, got, (before, sampler.peak(), after))
    finally:
        sampler.done.set()
        proc.send_signal(signal.SIGTERM)
        try:
            code = proc.wait(timeout=30)
        except subprocess.TimeoutExpired:
            proc.kill()
            code = proc.wait()
    warnings = [line.rstrip() for line in server_log if " WARNING " in line or " ERROR " in line]
    print(f"  server             exit {code} after SIGTERM; {len(warnings)} warning/error lines logged")
    for line in warnings[:8]:
        print(f"    {line}")
    tmp.cleanup()
    return 0 if code == 0 else 1


if __name__ == "__main__":
    sys.exit(main())
