"""The live 3D view (`actsense run --view`, `actsense view RUN.jsonl`) in a real browser: headless
Chromium (Debian's `chromium` and `chromium-driver`) driven by selenium, WebGL on SwiftShader.

The page is loaded during a fig8 run and for the log that run wrote; the test reads what the
page shows (the panel's figures, the lit subtask, one row per contact) against the log, and
compares screenshots of the 3D scene: not blank, different at two timeline positions, and the
live page's last frame the same picture as the recorded log's.
"""

from __future__ import annotations

import io
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
TASK = ROOT / "tasks" / "fig8" / "v_block_decoupled.yaml"
CHROMIUM, DRIVER = (
    shutil.which("chromium") or "/usr/bin/chromium",
    shutil.which("chromedriver") or "/usr/bin/chromedriver",
)
SHOTS = Path(os.environ.get("ACTSENSE_VIEW_SHOTS", "/tmp/view-shots"))
WAIT_S = 90.0  # a loaded machine renders WebGL in software slowly; an idle one takes a few seconds


@pytest.fixture(scope="module")
def browser():
    if not (Path(CHROMIUM).exists() and Path(DRIVER).exists()):
        pytest.skip("headless Chromium is missing: apt-get install -y chromium chromium-driver (as .ci/run does)")
    pytest.importorskip("viser", reason="viser is missing: pip install -e '.[view]'")
    pytest.importorskip("PIL.Image", reason="pillow is missing: pip install -e '.[test]'")
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is missing: pip install -e '.[test]'")
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = CHROMIUM
    for a in (
        "--headless=new",
        "--no-sandbox",
        "--disable-dev-shm-usage",
        "--use-gl=angle",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--window-size=1000,700",
    ):
        opts.add_argument(a)
    # no speculative connections: a socket opened ahead and left silent holds the server's
    # stop (after Ctrl-C) for up to 6 s (docs/view.md)
    opts.add_experimental_option("prefs", {"net.network_prediction_options": 2})
    driver = webdriver.Chrome(options=opts, service=Service(DRIVER))
    driver.set_page_load_timeout(WAIT_S)
    driver.set_script_timeout(WAIT_S)
    yield driver
    driver.quit()


def _actsense(*args: str, **kw) -> subprocess.Popen:
    """The command in a process whose Ctrl-C (SIGINT) does what a terminal's does, also when this
    suite runs with SIGINT ignored (started in the background from a script: Python then raises
    no KeyboardInterrupt, and the command would never see the test's Ctrl-C)."""
    exe = Path(sys.executable).with_name("actsense")
    return subprocess.Popen(
        [str(exe), *args],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        preexec_fn=_default_sigint,
        **kw,
    )


def _default_sigint() -> None:
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def _url(proc: subprocess.Popen) -> str:
    """The page's URL from the command's stderr (its first lines)."""
    seen = []
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            break
        seen.append(line)
        m = re.search(r"(http://127\.0\.0\.1:\d+/)", line)
        if m:
            return m.group(1)
    proc.kill()
    raise AssertionError(f"no URL on stderr: {''.join(seen)}{proc.stderr.read()}")


def _page(driver) -> dict:
    """What the panel shows: the status's data attributes, the lit nodes, the contact rows."""
    return driver.execute_script(
        """
        const s = document.querySelector('.as-status');
        const g = document.querySelector('.as-graph');
        return {
          status: s ? Object.assign({}, s.dataset) : null,
          text: s ? s.innerText : '',
          current: g ? g.dataset.current : null,
          lit: Array.from(document.querySelectorAll('.as-node.as-current')).map(e => e.dataset.node),
          contacts: Array.from(document.querySelectorAll('.as-contact')).map(e => Number(e.dataset.i)),
          canvas: document.querySelectorAll('canvas').length,
        };
        """
    )


def _wait(driver, ok, what: str) -> dict:
    deadline = time.monotonic() + WAIT_S
    page = {}
    while time.monotonic() < deadline:
        page = _page(driver)
        if page["status"] and ok(page):
            return page
        time.sleep(0.25)
    raise AssertionError(f"the page never showed {what}: {page}")


def _click(driver, label: str) -> None:
    from selenium.webdriver.common.by import By

    driver.find_element(By.XPATH, f"//button[normalize-space(.)='{label}']").click()


def _scene_shot(driver, name: str) -> np.ndarray:
    """A screenshot (saved under SHOTS), cropped to the 3D scene left of the panel, as (H, W, 3)
    floats, once the scene has settled: the last update reaches a later rendered frame, later
    still on a loaded machine (software WebGL), so shots are taken until two in a row agree."""
    from PIL import Image

    def shot() -> tuple[bytes, np.ndarray]:
        png = driver.get_screenshot_as_png()
        img = np.asarray(Image.open(io.BytesIO(png)).convert("RGB"), dtype=float)
        h, w, _ = img.shape
        return png, img[int(0.25 * h) : int(0.95 * h), : int(0.58 * w)]  # below the GL notice, left of the panel

    time.sleep(1.0)
    png, img = shot()
    deadline = time.monotonic() + 20.0
    while time.monotonic() < deadline:
        time.sleep(0.75)
        png, nxt = shot()
        settled = np.abs(nxt - img).mean() < 0.05
        img = nxt
        if settled:
            break
    SHOTS.mkdir(parents=True, exist_ok=True)
    (SHOTS / name).write_bytes(png)
    return img


def _not_blank(img: np.ndarray) -> None:
    colours = len(np.unique(img.reshape(-1, 3).astype(np.uint8), axis=0))
    assert img.std() > 5 and colours > 50, f"the scene looks blank (std {img.std():.1f}, {colours} colours)"


def _log(path: Path) -> list[dict]:
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


def _stop(proc: subprocess.Popen) -> tuple[int, str, str]:
    """Ctrl-C, as a user stops the view; a process that has not exited WAIT_S later is killed
    (never left behind) and the test fails saying so."""
    proc.send_signal(signal.SIGINT)
    try:
        out, err = proc.communicate(timeout=WAIT_S)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, err = proc.communicate()
        raise AssertionError(f"{proc.args[1:3]} did not exit {WAIT_S:g} s after Ctrl-C; killed. stderr: {err}")
    return proc.returncode, out, err


@pytest.mark.slow
def test_live_run_then_its_log(browser, tmp_path):
    log = tmp_path / "fig8.jsonl"
    run = _actsense(
        "run", str(TASK), "--seed", "3", "--log", str(log), "--quiet", "--view", "--view-port", "0", "--view-wait"
    )
    try:
        url = _url(run)
        browser.get(url)  # the run waits for this browser, then moves
        live = _wait(browser, lambda p: "the run ended" in p["text"], "the end of the run")
        live_img = _scene_shot(browser, "live-end.png")  # while the page is still served
    finally:
        code, out, err = _stop(run)
    assert "the run is over; its view stays at" in err, err
    assert "viser" not in out and out.startswith(("LOCALIZED", "NOT LOCALIZED")), out  # stdout: the summary only
    records = _log(log)
    actions = [r for r in records if r["type"] == "action"]
    executed = {r["i"]: r for r in records if r["type"] == "executed"}
    end = records[-1]
    assert end["type"] == "end" and code == (0 if end["localized"] else 1), err
    contacts = [i for i, r in executed.items() if r["observation"]["contact"]]
    assert int(live["status"]["actions"]) == len(actions) == end["actions"]
    assert live["contacts"] == contacts and len(contacts) == end["contacts"]
    assert live["status"]["subtask"] == actions[-1]["subtask"] and f"[{actions[-1]['subtask']}]" in live["text"]
    assert live["lit"] == [end["final_state"]] and live["canvas"] >= 1
    _not_blank(live_img)

    view = _actsense("view", str(log), "--port", "0")
    try:
        browser.get(_url(view))
        n = len(actions)
        rec = _wait(browser, lambda p: p["status"].get("actions") == str(n), f"{n} actions")
        assert rec["contacts"] == contacts and rec["lit"] == [end["final_state"]]
        end_img = _scene_shot(browser, "recorded-end.png")
        _not_blank(end_img)

        back = n // 2
        # a click at a time, each seen on the page before the next: four clicks sent at once
        # sometimes reach the server as three (the browser page drops one)
        for k in range(n - 1, back - 1, -1):
            _click(browser, "previous")
            mid = _wait(browser, lambda p, k=k: p["status"].get("action") == str(k), f"action {k} on the timeline")
        assert mid["status"]["mode"] == "scrubbing"
        assert mid["contacts"] == [i for i in contacts if i <= actions[back - 1]["i"]]
        assert mid["status"]["subtask"] == actions[back - 1]["subtask"] and mid["lit"] == [actions[back - 1]["subtask"]]
        mid_img = _scene_shot(browser, "recorded-mid.png")
        _not_blank(mid_img)

        _click(browser, "live")
        _wait(browser, lambda p: p["status"].get("mode") == "live" and p["status"]["action"] == str(n), "live again")
    finally:
        code, _, err = _stop(view)
    assert code == 0, err
    scrubbed = np.abs(mid_img - end_img).mean()
    same_log = np.abs(live_img - end_img).mean()
    assert scrubbed > 0.5, f"the timeline's two positions look the same (mean |diff| {scrubbed:.2f})"
    assert same_log < scrubbed / 2, f"the live page's end and the log's differ ({same_log:.2f} vs {scrubbed:.2f})"


def test_view_of_a_missing_log_is_one_line(tmp_path):
    p = _actsense("view", str(tmp_path / "nothing.jsonl"), "--port", "0", "--wait-start", "0")
    out, err = p.communicate(timeout=60)
    assert p.returncode == 2 and "Traceback" not in err and "no such run log" in err, err


def test_without_the_view_extra_a_one_line_error(tmp_path):
    """viser not importable: `run --view` and `view` say which extra to install, in one line."""
    code = (
        "import sys; sys.modules['viser'] = None\n"
        "from actsense.engine.cli.main import main\n"
        "sys.exit(main(sys.argv[1:]))"
    )
    for args in (
        ["view", str(tmp_path / "any.jsonl")],
        ["run", str(TASK), "--view", "--quiet", "--log", str(tmp_path / "r.jsonl")],
    ):
        p = subprocess.run([sys.executable, "-c", code, *args], cwd=ROOT, capture_output=True, text=True, timeout=120)
        assert p.returncode == 2, p.stderr
        assert p.stderr.strip().splitlines() == [
            "actsense: error: the live view needs viser: pip install 'actsense[view]'"
        ], p.stderr
        assert not (tmp_path / "r.jsonl").exists()  # nothing ran


def test_the_status_names_the_resting_face(tmp_path):
    """A task with a face DOF: the panel's status says the estimated resting face after each
    action, and at the end whether it is the right one (no browser needed)."""
    pytest.importorskip("viser", reason="viser is missing: pip install -e '.[view]'")
    from actsense.engine.build.loader import load_task
    from actsense.engine.run.compose import compose_run
    from actsense.engine.run.plan import RunPlan
    from actsense.engine.tools.view.feed import DONE, LogFollower
    from actsense.engine.tools.view.page import RunView

    task = load_task(ROOT / "tasks" / "examples" / "any_face_v_block.yaml")[0]
    log = tmp_path / "any_face.jsonl"
    res = compose_run(RunPlan(task, 5, log_path=str(log))).run()
    view = RunView(task, port=0)
    try:
        for record in LogFollower(log).read_new():
            view.put(record)
        view.put(DONE)
        assert view.done.wait(60)
        n = view._count()
        first, last = view._status_html(1), view._status_html(n)
    finally:
        view.close()
    assert n == res.actions and re.search(r"resting face \d", first)
    assert f"resting face {res.face['estimate']} (" in last and "the right face" in last


def test_quick_clicks_each_step_the_timeline(tmp_path, monkeypatch):
    """viser runs button callbacks on its thread pool, several at once: four clicks on
    "previous" arriving together step back four actions, none lost (no browser needed)."""
    pytest.importorskip("viser", reason="viser is missing: pip install -e '.[view]'")
    import threading

    from actsense.engine.build.loader import load_task
    from actsense.engine.tools.view.page import RunView

    task = load_task(TASK)[0]
    view = RunView(task, port=0)
    try:

        def count():  # widen the window between reading the shown action and setting it
            time.sleep(0.02)
            return 8

        monkeypatch.setattr(view, "_count", count)
        clicks = [threading.Thread(target=view._step, args=(-1,)) for _ in range(4)]
        for t in clicks:
            t.start()
        for t in clicks:
            t.join()
        assert view._shown == 4
    finally:
        view.close()
