"""The run's wall time with and without the live view: `python -m actsense.engine.tools.view.bench`.

Same task, same seeds on every side, the sides interleaved seed by seed (so a machine's load
drifts over all of them alike): ``none`` (no view), ``server`` (the view attached, no browser),
``browser`` (the view attached and a headless Chromium showing the page, WebGL in software).
Prints each side's mean wall seconds with a 95 % confidence interval, and each side's paired
difference from ``none`` in per cent with its interval. Needs viser and, for ``browser``,
selenium and /usr/bin/chromium with /usr/bin/chromedriver.
"""

from __future__ import annotations

import argparse
import time

import numpy as np


def mean_ci(x) -> tuple[float, float]:
    """Mean and the half-width of its 95 % confidence interval (Student's t, n - 1 degrees of freedom)."""
    from scipy import stats

    x = np.asarray(x, dtype=float)
    if len(x) < 2:
        return float(x.mean()), float("nan")
    return float(x.mean()), float(stats.t.ppf(0.975, len(x) - 1) * x.std(ddof=1) / np.sqrt(len(x)))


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


def main(argv=None) -> int:
    from actsense.engine.build.loader import load_task
    from actsense.engine.run.compose import compose_run
    from actsense.engine.run.plan import RunPlan
    from actsense.engine.tools.view.page import RunView

    ap = argparse.ArgumentParser(prog="python -m actsense.engine.tools.view.bench", description=__doc__)
    ap.add_argument("--task", default="tasks/fig8/v_block_decoupled.yaml")
    ap.add_argument("--seeds", type=int, default=8, help="seeds 1..N (default 8)")
    ap.add_argument("--sides", default="none,server,browser")
    ap.add_argument("--log-dir", default="/tmp/actsense-view-bench")
    args = ap.parse_args(argv)
    sides = args.sides.split(",")
    task, _ = load_task(args.task)
    view = RunView(task, port=0)
    driver = _browser(view.url) if "browser" in sides else None
    if driver is not None:
        view.wait_for_browser(120)

    def one(seed: int, side: str) -> float:
        listeners = () if side == "none" else (view.feed(),)
        if driver is not None:  # the page is open only on the browser side
            if side == "browser" and not view.browsers():
                driver.get(view.url)
                view.wait_for_browser(120)
            elif side != "browser" and view.browsers():
                driver.get("about:blank")
                while view.browsers():
                    time.sleep(0.05)
        plan = RunPlan(task, seed, log_path=f"{args.log_dir}/{side}-seed{seed}.jsonl", listeners=listeners)
        run = compose_run(plan)
        t0 = time.perf_counter()
        run.run()
        return time.perf_counter() - t0

    one(0, "none")  # warm-up: kernels and caches
    wall = {s: [] for s in sides}
    for seed in range(1, args.seeds + 1):
        order = sides if seed % 2 else sides[::-1]
        for side in order:
            wall[side].append(one(seed, side))
    frames = view.frames_drawn
    if driver is not None:
        driver.quit()
    view.close()
    print(f"{args.task}: run wall time, seeds 1..{args.seeds}, sides interleaved ({frames} view frames drawn)")
    base = np.asarray(wall[sides[0]])
    for side in sides:
        m, ci = mean_ci(wall[side])
        line = f"  {side:8s} {m:7.3f} s ± {ci:.3f} (95 % CI, n={len(wall[side])})"
        if side != sides[0]:
            dm, dci = mean_ci(100.0 * (np.asarray(wall[side]) - base) / base)
            line += f"   vs {sides[0]}: {dm:+.1f} % ± {dci:.1f} (paired)"
        print(line)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
