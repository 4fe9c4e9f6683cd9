"""The run's wall time with and without the live view: `python -m actsense.engine.tools.view.bench`.

Same task, same seeds on every side, the sides interleaved seed by seed (so a machine's load
drifts over all of them alike): ``none`` (no view), ``server`` (the view attached, no browser),
``browser`` (the view attached and a headless Chromium showing the page, WebGL in software),
``browser-viser`` (the same with viser's default lighting, an environment map and shadow maps,
which the view turns off).
With ``--realtime F`` every run goes the way it meets a robot: through the robot link to a
loopback ``actsense serve --driver sim`` whose moves take F times their motion time of wall time
(1: a robot's pace), so the page draws between touches as it would next to a robot.
Prints each side's mean wall seconds with a 95 % confidence interval, each side's paired
difference from ``none`` in per cent with its interval, and the CPU seconds the browser's
processes used per second of each side's runs and the CPU seconds of the run's own process (all
its threads: the run, the view's render thread, viser's event loop) per run (figures the machine's
other load does not inflate the way it inflates wall time). Needs viser and, for ``browser``, selenium, psutil and
/usr/bin/chromium with /usr/bin/chromedriver.
"""

from __future__ import annotations

import argparse
import contextlib
import time
from pathlib import Path

import numpy as np


def mean_ci(x) -> tuple[float, float]:
    """Mean and the half-width of its 95 % confidence interval (Student's t, n - 1 degrees of freedom)."""
    from scipy import stats

    x = np.asarray(x, dtype=float)
    if len(x) < 2:
        return float(x.mean()), float("nan")
    return float(x.mean()), float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x)))


def browser_cpu_seconds() -> float:
    """CPU seconds (user + system) used so far by every running Chromium process."""
    import psutil

    total = 0.0
    for p in psutil.process_iter(["name"]):
        if "chrom" in (p.info["name"] or ""):
            try:
                t = p.cpu_times()
            except psutil.Error:
                continue
            total += t.user + t.system
    return total


def _browser(url: str):
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = "/usr/bin/chromium"
    for a in ("--headless=new", "--no-sandbox", "--use-gl=angle", "--use-angle=swiftshader", "--window-size=1000,700"):
        opts.add_argument(a)
    opts.add_argument("--enable-unsafe-swiftshader")
    d = webdriver.Chrome(options=opts, service=Service("/usr/bin/chromedriver"))
    d.get(url)
    return d


def _show_side(view, driver, side: str) -> None:
    """Set the page up for ``side``: its lighting, and the browser on the page or off it."""
    browser = side.startswith("browser")
    if browser:
        viser_lights = side == "browser-viser"
        view.server.scene.configure_environment_map(hdri="city" if viser_lights else None)
        view.server.scene.configure_default_lights(cast_shadow=viser_lights)
    if driver is None:
        return
    if browser and not view.browsers():
        driver.get(view.url)
        view.wait_for_browser(120)
    elif not browser and view.browsers():
        # close the page's tab: a navigation away can keep its connection open (seen with
        # Chromium 156, which then still counts as a browser on the page)
        page = driver.current_window_handle
        driver.switch_to.new_window("tab")
        blank = driver.current_window_handle
        driver.switch_to.window(page)
        driver.close()
        driver.switch_to.window(blank)
        deadline = time.monotonic() + 30
        while view.browsers():
            if time.monotonic() > deadline:
                raise RuntimeError("the page was closed but the view still counts a browser on it")
            time.sleep(0.05)


def _at_rest(view, driver, seconds: float) -> dict:
    """Browser CPU seconds per second with the last run's page open and nothing changing, in the
    view's lighting and in viser's default one."""
    out = {}
    for side in ("browser", "browser-viser"):
        _show_side(view, driver, side)
        time.sleep(3.0)  # the lighting's change drawn
        c0, t0 = browser_cpu_seconds(), time.monotonic()
        time.sleep(seconds)
        out[side] = (browser_cpu_seconds() - c0) / (time.monotonic() - t0)
    return out


def _print(task: str, seeds: int, sides: list, wall: dict, cpu: dict, own: dict, frames: int, realtime) -> None:
    how = (
        "in-process simulator" if realtime is None else f"through the link, a simulated robot at realtime {realtime:g}"
    )
    print(f"{task}: run wall time, seeds 1..{seeds}, sides interleaved, {how} ({frames} view frames drawn)")
    base = np.asarray(wall[sides[0]])
    for side in sides:
        m, ci = mean_ci(wall[side])
        line = f"  {side:13s} {m:7.3f} s ± {ci:.3f} (95 % CI, n={len(wall[side])})"
        if side != sides[0]:
            dm, dci = mean_ci(100.0 * (np.asarray(wall[side]) - base) / base)
            line += f"   vs {sides[0]}: {dm:+.1f} % ± {dci:.1f} (paired)"
        om, oci = mean_ci(own[side])
        line += f"   run process CPU {om:.2f} ± {oci:.2f} s"
        if cpu[side]:
            cm, cci = mean_ci(cpu[side])
            line += f"   browser CPU {cm:.2f} ± {cci:.2f} s per s"
        print(line)


def main(argv=None) -> int:
    from actsense.engine.backends.table import parse_backend
    from actsense.engine.build.loader import load_task
    from actsense.engine.link.loopback import serving
    from actsense.engine.run.compose import compose_run
    from actsense.engine.run.plan import RunPlan
    from actsense.engine.tools.view.page import RunView

    ap = argparse.ArgumentParser(prog="python -m actsense.engine.tools.view.bench", description=__doc__)
    ap.add_argument("--task", default="tasks/fig8/v_block_decoupled.yaml")
    ap.add_argument("--seeds", type=int, default=8, help="seeds 1..N (default 8)")
    ap.add_argument("--sides", default="none,server,browser")
    ap.add_argument("--log-dir", default="/tmp/actsense-view-bench")
    ap.add_argument(
        "--realtime",
        type=float,
        default=None,
        metavar="F",
        help="run through the robot link to a simulated robot whose moves take F x their motion time "
        "(1: a robot's pace; default: the simulator in-process, as fast as it computes)",
    )
    ap.add_argument(
        "--rest", type=float, default=15.0, help="seconds of the page at rest to measure per lighting (0: none)"
    )
    args = ap.parse_args(argv)
    sides = args.sides.split(",")
    task, _ = load_task(args.task)
    view = RunView(task, port=0)
    driver = _browser(view.url) if any(s.startswith("browser") for s in sides) else None
    if driver is not None:
        view.wait_for_browser(120)

    def one(seed: int, side: str) -> float:
        listeners = () if side == "none" else (view.feed(),)
        _show_side(view, driver, side)
        log = f"{args.log_dir}/{side}-seed{seed}.jsonl"
        with contextlib.ExitStack() as stack:
            backend = None
            if args.realtime is not None:
                server = ["--driver", "sim", "--task", str(args.task), "--seed", str(seed)]
                address, _ = stack.enter_context(serving(server + ["--realtime", str(args.realtime)], Path.cwd()))
                backend = parse_backend(f"tcp://{address}")
            run = compose_run(RunPlan(task, seed, backend=backend, log_path=log, listeners=listeners))
            c0 = browser_cpu_seconds() if driver is not None else 0.0
            t0, p0 = time.perf_counter(), time.process_time()
            run.run()
            dt = time.perf_counter() - t0
            own[side].append(time.process_time() - p0)
        if driver is not None:
            cpu[side].append((browser_cpu_seconds() - c0) / dt)
        return dt

    wall = {s: [] for s in sides}
    cpu: dict[str, list] = {s: [] for s in sides}
    own: dict[str, list] = {s: [] for s in sides}  # CPU s of this process (every thread) per run
    one(0, "none")  # warm-up: kernels and caches
    cpu["none"].clear()
    own["none"].clear()
    for seed in range(1, args.seeds + 1):
        order = sides if seed % 2 else sides[::-1]
        for side in order:
            wall[side].append(one(seed, side))
    frames = view.frames_drawn
    rest = _at_rest(view, driver, args.rest) if driver is not None and args.rest > 0 else {}
    if driver is not None:
        driver.quit()
    view.close()
    _print(args.task, args.seeds, sides, wall, cpu, own, frames, args.realtime)
    for side, per_s in rest.items():
        print(f"  page at rest after the runs, {side:13s}: browser CPU {per_s:.2f} s per s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
