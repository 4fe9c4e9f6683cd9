"""`actsense report RESULTS... -o DIR`: an HTML page and a Markdown file with the tables and
plots a reader of the paper expects, from bench results (and the run logs they name).

- per task (and setting): success rate (Wilson 95 % interval) and target error (mean, t 95 %)
- the CDF of the time to localize, per action-selection scheme
- Table 2 and Table 3 beside the paper's figures (paper.py)
- mass within the tolerance against time (the paper's Fig. 9), from the run logs
"""

from __future__ import annotations

import html
import json
import sys
from pathlib import Path

import numpy as np

from actsense.engine.experiments.summary import summarize
from actsense.engine.errors import ActsenseError
from actsense.engine.runlog.recording import read_recording
from actsense.engine.experiments import paper
from actsense.engine.experiments.deps import require
from actsense.engine.experiments.results import dedupe, group, read_results
from actsense.engine.experiments.stats import diff_ci


def pyplot():
    """matplotlib's pyplot on the Agg backend (files only), or the one-line error naming the extra."""
    mpl = require("matplotlib", "actsense report / plot")
    mpl.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def add_parser(sub) -> None:
    r = sub.add_parser(
        "report", help="HTML + Markdown report of bench results: tables, CIs, CDFs, the paper's tables beside ours"
    )
    r.add_argument("results", nargs="+", help="results files written by `actsense bench` (.parquet or .csv)")
    r.add_argument(
        "-o", "--output", required=True, metavar="DIR", help="directory for index.html, report.md and the plots"
    )
    r.add_argument("--title", default="actsense bench report")
    r.set_defaults(func=cmd_report)


# ------------------------------------------------------------------ document blocks


class Doc:
    """Blocks rendered to both Markdown and HTML."""

    def __init__(self, title: str) -> None:
        self.title = title
        self.blocks: list[tuple] = []

    def h(self, text: str) -> None:
        self.blocks.append(("h", text))

    def p(self, text: str) -> None:
        self.blocks.append(("p", text))

    def table(self, head: list[str], rows: list[list]) -> None:
        self.blocks.append(("table", head, rows))

    def img(self, file: str, caption: str) -> None:
        self.blocks.append(("img", file, caption))

    def markdown(self) -> str:
        out = [f"# {self.title}", ""]
        for b in self.blocks:
            if b[0] == "h":
                out += [f"## {b[1]}", ""]
            elif b[0] == "p":
                out += [b[1], ""]
            elif b[0] == "table":
                out += ["| " + " | ".join(b[1]) + " |", "|" + "---|" * len(b[1])]
                out += ["| " + " | ".join(str(c) for c in r) + " |" for r in b[2]] + [""]
            else:
                out += [f"![{b[2]}]({b[1]})", "", f"*{b[2]}*", ""]
        return "\n".join(out)

    def html(self) -> str:
        e = html.escape
        out = [
            "<!doctype html><html><head><meta charset='utf-8'>",
            f"<title>{e(self.title)}</title>",
            (
                "<style>body{font-family:sans-serif;max-width:1100px;margin:2em auto;color:#222}"
                "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:3px 8px;"
                "text-align:right}td:first-child,th:first-child{text-align:left}th{background:#f3f3f3}"
                "img{max-width:100%}figcaption{color:#555;font-size:90%}</style></head><body>"
            ),
            f"<h1>{e(self.title)}</h1>",
        ]
        for b in self.blocks:
            if b[0] == "h":
                out.append(f"<h2>{e(b[1])}</h2>")
            elif b[0] == "p":
                out.append(f"<p>{e(b[1])}</p>")
            elif b[0] == "table":
                out.append("<table><tr>" + "".join(f"<th>{e(h)}</th>" for h in b[1]) + "</tr>")
                out += ["<tr>" + "".join(f"<td>{e(str(c))}</td>" for c in r) + "</tr>" for r in b[2]]
                out.append("</table>")
            else:
                out.append(f"<figure><img src='{e(b[1])}' alt='{e(b[2])}'><figcaption>{e(b[2])}</figcaption></figure>")
        out.append("</body></html>")
        return "\n".join(out)


# ------------------------------------------------------------------ formatting


def _pm(mean, half, scale=1.0, fmt="{:.1f}") -> str:
    if mean is None:
        return "-"
    return fmt.format(mean * scale) + ("" if half is None else " ± " + fmt.format(half * scale))


def _rate(s) -> str:
    lo, hi = s["success_rate_ci95"]
    return f"{s['success_rate'] * 100:.0f} % ({lo * 100:.0f}-{hi * 100:.0f})" if lo is not None else "-"


def _slowdowns(summaries) -> list[float]:
    return sorted({float(s["settings"].get("compute_slowdown", 1.0)) for s in summaries})


def _selector_key(s, several_slowdowns: bool) -> str:
    key = s["selector"] or "?"
    if several_slowdowns:
        key += f" (slowdown x{float(s['settings'].get('compute_slowdown', 1.0)):g})"
    return key


# ------------------------------------------------------------------ plots


def plot_success(plt, summaries, path: Path) -> None:
    labels = [s["label"] for s in summaries]
    rate = np.array([s["success_rate"] for s in summaries]) * 100
    lo = np.array([s["success_rate_ci95"][0] or 0 for s in summaries]) * 100
    hi = np.array([s["success_rate_ci95"][1] or 0 for s in summaries]) * 100
    fig, ax = plt.subplots(figsize=(8, 0.45 * len(labels) + 1.5), layout="constrained")
    y = np.arange(len(labels))
    ax.barh(y, rate, color="#4c8bd6", xerr=[np.clip(rate - lo, 0, None), np.clip(hi - rate, 0, None)], capsize=3)
    ax.set_yticks(y, labels)
    ax.invert_yaxis()
    ax.set_xlim(0, 105)
    ax.set_xlabel("localized (%), Wilson 95 % interval")
    ax.set_title("Success rate per task")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_error(plt, groups, summaries, path: Path) -> None:
    fig, ax = plt.subplots(figsize=(9, 0.45 * len(summaries) + 1.5), layout="constrained")
    rng = np.random.default_rng(0)  # jitter of the dots only
    for i, (g, s) in enumerate(zip(groups, summaries)):
        errs = np.array([r["target_error_m"] for r in g["runs"] if r["localized"] and r["target_error_m"] is not None])
        if errs.size:
            ax.scatter(errs * 1000, i + rng.uniform(-0.15, 0.15, errs.size), s=9, color="#999", zorder=2)
        if s["target_error_mean_m"] is not None:
            ax.errorbar(
                s["target_error_mean_m"] * 1000,
                i,
                xerr=(s["target_error_ci95_m"] or 0) * 1000,
                fmt="o",
                color="#c0392b",
                capsize=4,
                zorder=3,
            )
    ax.set_yticks(range(len(summaries)), [s["label"] for s in summaries])
    ax.invert_yaxis()
    ax.set_xlabel("target error, localized trials (mm): trials grey, mean ± t 95 % CI red")
    ax.set_title("Target error per task")
    ax.set_xlim(left=0)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_cdf(plt, groups, summaries, path: Path) -> None:
    several = len(_slowdowns(summaries)) > 1
    curves: dict[str, tuple[list, int]] = {}
    for g, s in zip(groups, summaries):
        key = _selector_key(s, several)
        times, n = curves.get(key, ([], 0))
        times += [r["time"]["total_s"] for r in g["runs"] if r["localized"]]
        curves[key] = (times, n + len(g["runs"]))
    fig, ax = plt.subplots(figsize=(10.5, 4.5), layout="constrained")
    for key, (times, n) in sorted(curves.items()):
        t = np.sort(np.asarray(times, dtype=float))
        frac = np.arange(1, t.size + 1) / max(n, 1)
        ax.step(
            np.concatenate([[0.0], t]), np.concatenate([[0.0], frac]), where="post", lw=2, label=f"{key} ({t.size}/{n})"
        )
    ax.set_xlabel("time to localize (s, simulated task time)")
    ax.set_ylabel("fraction of trials localized")
    ax.set_ylim(0, 1.02)
    ax.set_xlim(left=0)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax.set_title("Distribution of the time to localize, per action-selection scheme")
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_table2(plt, ours: list[tuple[str, dict]], path: Path) -> None:
    objs = [o for o, _ in ours]
    x = np.arange(len(objs))
    fig, ax = plt.subplots(figsize=(7, 4), layout="constrained")
    pe = [paper.TABLE2[o]["e_m"] * 1000 for o in objs]
    ps = [paper.TABLE2[o]["sigma_e_m"] * 1000 for o in objs]
    oe = [(s["target_error_mean_m"] or 0) * 1000 for _, s in ours]
    os_ = [(s["target_error_std_m"] or 0) * 1000 for _, s in ours]
    ax.bar(x - 0.2, pe, 0.4, yerr=ps, capsize=4, color="#bbb", label="paper (real robot): mean ± std")
    ax.bar(x + 0.2, oe, 0.4, yerr=os_, capsize=4, color="#4c8bd6", label="actsense (simulated): mean ± std")
    ax.set_xticks(x, objs)
    ax.set_ylabel("target error norm (mm)")
    ax.set_title("Table 2: localization error, paper against this bench")
    ax.legend()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_table3(plt, ours: list[tuple[str, float, dict]], path: Path) -> None:
    sels = list(paper.TABLE3)
    slows = sorted({sd for _, sd, _ in ours})
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), layout="constrained")
    width = 0.8 / (1 + len(slows))
    for ax, (pkey, okey, ckey, title) in zip(
        axes,
        [
            ("t_tot_s", "total_time_mean_s", "total_time_ci95_s", "task time"),
            ("t_2nd_s", "second_contact_mean_s", "second_contact_ci95_s", "time to second contact"),
        ],
    ):
        x = np.arange(len(sels))
        ax.bar(x - 0.4 + width / 2, [paper.TABLE3[s][pkey] for s in sels], width, color="#bbb", label="paper")
        for j, sd in enumerate(slows):
            vals = {sel: s for sel, d, s in ours if d == sd}
            means = [(vals[s][okey] or 0) if s in vals else 0 for s in sels]
            cis = [(vals[s][ckey] or 0) if s in vals else 0 for s in sels]
            ax.bar(
                x - 0.4 + width * (j + 1.5),
                means,
                width,
                yerr=cis,
                capsize=3,
                label=f"actsense, compute x{sd:g} (mean, t 95 %)",
            )
        ax.set_xticks(x, [paper.TABLE3[s]["name"] for s in sels])
        ax.set_ylabel("s")
        ax.set_title(f"Table 3: mean {title}")
        ax.legend(fontsize=8)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _mass_curve(log: str) -> tuple[np.ndarray, np.ndarray] | None:
    try:
        rec = read_recording(log)
    except ActsenseError:  # a missing or broken log: the figure goes without that run
        return None
    acts = [a for _, a in sorted(rec.actions.items())]
    if not acts:
        return None
    t = [0.0] + [a.timing.t for a in acts]
    m = [0.0] + [a.belief.mass_within for a in acts]
    if rec.end is not None:
        t.append(rec.end.time.total_s)
        m.append(m[-1])
    return np.asarray(t, dtype=float), np.asarray(m, dtype=float)


def fig9_end(series: dict[str, list[tuple[np.ndarray, np.ndarray]]], slowest_localized: float = 0.0) -> float:
    """The time axis' end: past the slowest localized trial (its curve reaches the stop level in
    view), else the 90th percentile of the runs' ends (a run that used up its budget does not
    stretch the axis)."""
    return max(np.percentile([c[0][-1] for cs in series.values() for c in cs], 90), slowest_localized, 1.0)


def plot_fig9(
    plt,
    series: dict[str, list[tuple[np.ndarray, np.ndarray]]],
    at_least: float,
    path: Path,
    slowest_localized: float = 0.0,
) -> None:
    fig, ax = plt.subplots(figsize=(10.5, 4.5), layout="constrained")
    t_end = fig9_end(series, slowest_localized)
    grid = np.linspace(0.0, t_end, 400)
    for i, (key, curves) in enumerate(sorted(series.items())):
        color = f"C{i}"
        vals = np.stack(
            [c[1][np.clip(np.searchsorted(c[0], grid, side="right") - 1, 0, c[1].size - 1)] for c in curves]
        )
        for v in vals[:30]:
            ax.plot(grid, v, color=color, alpha=0.08, lw=1)
        ax.plot(grid, np.median(vals, axis=0), color=color, lw=2.2, label=f"{key}: median of {len(curves)} runs")
        ax.fill_between(grid, np.percentile(vals, 25, axis=0), np.percentile(vals, 75, axis=0), color=color, alpha=0.2)
    ax.axhline(at_least, color="k", ls="--", lw=1, label=f"stop rule ({at_least:.0%} within the tolerance)")
    ax.set_xlabel("task time (s)")
    ax.set_ylabel("probability mass within the tolerance")
    ax.set_ylim(0, 1.02)
    ax.set_xlim(0, t_end)
    ax.grid(alpha=0.3)
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    ax.set_title("Mass within tolerance against time (cf. the paper's Fig. 9); band: quartiles")
    fig.savefig(path, dpi=110)
    plt.close(fig)


# ------------------------------------------------------------------ the command


def build_report(result_files: list[str], out: Path, title: str = "actsense bench report") -> dict:
    """Write out/index.html, out/report.md and the plots -> {"html", "markdown", "plots": [...]}."""
    plt = pyplot()
    rows = []
    for f in result_files:
        rows += read_results(f)
    rows = dedupe(rows)
    groups = [g for g in group(rows) if g["runs"]]
    if not groups:
        from actsense.engine.errors import ConfigError

        raise ConfigError(f"{', '.join(result_files)}: no finished trials to report")
    summaries = [summarize(g) for g in groups]
    out.mkdir(parents=True, exist_ok=True)
    doc = Doc(title)
    plots: list[str] = []
    n_err = sum(len(g["errors"]) for g in group(rows))
    doc.p(
        f"{len(rows)} trials from {', '.join(result_files)}; {n_err} could not run. Times are simulated task "
        f"time (motion plus compute scaled by the slowdown). ± is the 95 % confidence half-width (Student t); "
        f"success ranges are Wilson 95 % intervals. Paper: {paper.CITATION}."
    )

    doc.h("Per task")
    doc.table(
        [
            "task",
            "selector",
            "trials",
            "localized (95 % CI)",
            "target error mm",
            "actions",
            "task time s",
            "time to 2nd contact s",
        ],
        [
            [
                s["label"],
                s["selector"] or "-",
                s["trials"],
                _rate(s),
                _pm(s["target_error_mean_m"], s["target_error_ci95_m"], 1000, "{:.2f}"),
                _pm(s["actions_mean"], s["actions_ci95"]),
                _pm(s["total_time_mean_s"], s["total_time_ci95_s"]),
                _pm(s["second_contact_mean_s"], s["second_contact_ci95_s"]),
            ]
            for s in summaries
        ],
    )
    for name, fn, cap in (
        ("success.png", lambda p: plot_success(plt, summaries, p), "Success rate per task"),
        ("error.png", lambda p: plot_error(plt, groups, summaries, p), "Target error per task"),
        (
            "cdf_time.png",
            lambda p: plot_cdf(plt, groups, summaries, p),
            "CDF of the time to localize per selector (a curve ends at its success rate)",
        ),
    ):
        fn(out / name)
        doc.img(name, cap)
        plots.append(name)

    faced = [s for s in summaries if "localized_right_face" in s]
    if faced:
        doc.h("The resting face")
        doc.p(
            "Tasks whose space has the resting face as a DOF: of the localized runs with a known true face, "
            "those on the true face or one alike to it (that touch cannot tell apart) and those on another."
        )
        doc.table(
            ["task", "trials", "localized", "on the right face", "on a wrong face", "wrong-face seeds"],
            [
                [
                    s["label"],
                    s["trials"],
                    s["localized"],
                    s["localized_right_face"],
                    s["localized_wrong_face"],
                    ", ".join(str(x) for x in s["wrong_face_seeds"]) or "-",
                ]
                for s in faced
            ],
        )

    order = list(paper.TABLE2)
    t2 = sorted(
        [(paper.TABLE2_TASKS[s["task"]], s) for s in summaries if s["task"] in paper.TABLE2_TASKS],
        key=lambda x: order.index(x[0]),
    )
    if t2:
        doc.h("Table 2: localization error beside the paper")
        doc.p(
            "The paper's errors were measured on a real robot against a hand-placed ground truth (about 2 mm of "
            "its own error); ours are simulated with the noise the task file declares. feature_part stands in "
            "for the paper's ergonomics mock-up, whose mesh is not published."
        )
        doc.table(
            [
                "object",
                "paper e mm",
                "paper sigma_e mm",
                "our task",
                "our e mm (95 % CI)",
                "our sigma_e mm",
                "localized",
            ],
            [
                [
                    o,
                    f"{paper.TABLE2[o]['e_m'] * 1000:.1f}",
                    f"{paper.TABLE2[o]['sigma_e_m'] * 1000:.1f}",
                    s["label"],
                    _pm(s["target_error_mean_m"], s["target_error_ci95_m"], 1000, "{:.2f}"),
                    _pm(s["target_error_std_m"], None, 1000, "{:.2f}"),
                    f"{s['localized']}/{s['trials']}",
                ]
                for o, s in t2
            ],
        )
        plot_table2(plt, t2, out / "table2.png")
        doc.img("table2.png", "Table 2: mean error norm ± its standard deviation, paper and this bench")
        plots.append("table2.png")

    t3 = [
        (paper.TABLE3_TASKS[s["task"]], float(s["settings"].get("compute_slowdown", 1.0)), s)
        for s in summaries
        if s["task"] in paper.TABLE3_TASKS
    ]
    if t3:
        doc.h("Table 3: act-reason, entropy minimization and random selection beside the paper")
        doc.p(
            "Mean task-execution time and time to the second contact, with the t 95 % interval. A bench's "
            "simulated clock charges motion time plus the cost model's compute time (the counted work of "
            "each primitive, in seconds fitted on the development machine by `actsense benchmark clock`), "
            "times the compute slowdown (to model a slower controller): deterministic, the same on any "
            "machine and under any load."
        )
        doc.table(
            [
                "selector",
                "compute slowdown",
                "paper t_tot s",
                "our t_tot s",
                "paper t_2nd s",
                "our t_2nd s",
                "localized",
            ],
            [
                [
                    paper.TABLE3[k]["name"],
                    f"x{sd:g}",
                    f"{paper.TABLE3[k]['t_tot_s']:.1f}",
                    _pm(s["total_time_mean_s"], s["total_time_ci95_s"]),
                    f"{paper.TABLE3[k]['t_2nd_s']:.1f}",
                    _pm(s["second_contact_mean_s"], s["second_contact_ci95_s"]),
                    f"{s['localized']}/{s['trials']}",
                ]
                for k, sd, s in sorted(t3, key=lambda x: (x[1], list(paper.TABLE3).index(x[0])))
            ],
        )
        groups_by_id = {id(s): g for g, s in zip(groups, summaries)}
        lines = []
        for sd in sorted({sd for _, sd, _ in t3}):
            at = {k: s for k, d, s in t3 if d == sd}
            if "act_reason" not in at:
                continue
            ar = [r["time"]["total_s"] for r in groups_by_id[id(at["act_reason"])]["runs"]]
            for other in ("entropy_min", "random"):
                if other not in at:
                    continue
                # on the same basis as ours, (other - act-reason) / other, from the paper's Table 3
                # (its text's 52 % and 35 % divide the same differences by act-reason's time)
                p_ar, p_ot = paper.TABLE3["act_reason"]["t_tot_s"], paper.TABLE3[other]["t_tot_s"]
                paper_cut = f"{(p_ot - p_ar) / p_ot * 100:.0f} %"
                ot = [r["time"]["total_s"] for r in groups_by_id[id(at[other])]["runs"]]
                d, h = diff_ci(ar, ot)
                if d is None:
                    continue
                rel = -d / float(np.mean(ot)) * 100 if np.mean(ot) else float("nan")
                lines.append(
                    f"compute x{sd:g}: act-reason minus {paper.TABLE3[other]['name']}: "
                    f"{_pm(d, h)} s (Welch 95 %), {abs(rel):.0f} % {'shorter' if rel >= 0 else 'longer'} "
                    f"(paper: {paper_cut} shorter)"
                )
        if lines:
            doc.p("Task time of act-reason against the others, difference of means: " + "; ".join(lines) + ".")
        plot_table3(plt, t3, out / "table3.png")
        doc.img("table3.png", "Table 3: paper (grey) and this bench per compute slowdown, mean with t 95 % interval")
        plots.append("table3.png")

    # Fig. 9 from the run logs: the Table 3 benches if there are any, else every group
    chosen = [(g, s) for g, s in zip(groups, summaries) if s["task"] in paper.TABLE3_TASKS] or list(
        zip(groups, summaries)
    )
    several = len(_slowdowns([s for _, s in chosen])) > 1
    series: dict[str, list] = {}
    missing, slowest = 0, 0.0
    at_least = 0.8
    for g, s in chosen:
        key = _selector_key(s, several) if s["task"] in paper.TABLE3_TASKS else s["label"]
        for r in g["runs"]:
            curve = _mass_curve(r["log"]) if r.get("log") else None
            if curve is None:
                missing += 1
            else:
                series.setdefault(key, []).append(curve)
                if r.get("localized"):
                    slowest = max(slowest, float(curve[0][-1]))
    if series:
        doc.h("Mass within the tolerance against time (the paper's Fig. 9)")
        doc.p(
            "From the run logs: the probability mass of the target within the tolerance after each action, "
            "median and quartiles over the trials; the paper plots progress, this mass over the stop level."
            + (f" {missing} runs had no readable log." if missing else "")
        )
        plot_fig9(plt, series, at_least, out / "fig9_mass_within.png", slowest)
        doc.img("fig9_mass_within.png", "Mass within tolerance against time per selector")
        plots.append("fig9_mass_within.png")
    elif missing:
        doc.p(f"No run logs could be read ({missing} runs): no mass-within-tolerance plot.")

    (out / "report.md").write_text(doc.markdown(), encoding="utf-8")
    (out / "index.html").write_text(doc.html(), encoding="utf-8")
    (out / "summary.json").write_text(json.dumps({"tasks": summaries}, indent=2), encoding="utf-8")
    return {"html": str(out / "index.html"), "markdown": str(out / "report.md"), "plots": plots}


def cmd_report(args) -> int:
    res = build_report(args.results, Path(args.output), args.title)
    print(
        f"wrote {res['html']}, {res['markdown']} and {len(res['plots'])} plots ({', '.join(res['plots'])})",
        file=sys.stderr,
    )
    return 0
