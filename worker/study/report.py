"""The study's report: ``report.md``, one PNG per figure (Plotly, exported by kaleido through
Debian's chromium, offline), the curves and claims as CSV, and the raw snapshot (``data/``)
from which ``ugarl study report --from <out>/data`` rebuilds all of it without the API.
"""

from __future__ import annotations

import csv
import math
import os
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import plotly.graph_objects as go
from plotly.subplots import make_subplots

from worker.study.model import Study

PALETTE = ["#2563eb", "#dc2626", "#16a34a", "#9333ea", "#ea580c", "#0891b2", "#ca8a04"]
METRIC_NAMES = {"test_success": "test success", "safe_success": "safe success"}


def _rgba(hex_color: str, alpha: float) -> str:
    h = hex_color.lstrip("#")
    r, g, b = (int(h[i : i + 2], 16) for i in (0, 2, 4))
    return f"rgba({r},{g},{b},{alpha})"


def _steps(n: float) -> str:
    return f"{int(n):,}"


# --------------------------------------------------------------------------- figures


def curves_figure(fig: dict[str, Any]) -> go.Figure:
    panels = fig["panels"]
    cols = 2 if len(panels) > 1 else 1
    rows = math.ceil(len(panels) / cols)
    titles, empty = [], []
    for p in panels:
        seeds = max((len(line["seeds"]) for line in p["lines"]), default=0)
        submitted = sum(line["submitted"] for line in p["lines"])
        note = (
            f"{_steps(p['steps'])} steps, {seeds} seed(s)"
            if seeds
            else "queued, no result yet"
            if submitted
            else "not run here"
        )
        titles.append(f"{p['task']} ({note})")
        empty.append(not seeds and not submitted)
    out = make_subplots(rows=rows, cols=cols, subplot_titles=titles, shared_yaxes=False)
    for i, p in enumerate(panels):
        r, c = i // cols + 1, i % cols + 1
        for j, line in enumerate(p["lines"]):
            color = PALETTE[j % len(PALETTE)]
            if not line["x"]:
                continue
            pairs = zip(line["low"], line["high"], line["mean"], strict=True)
            lows, highs = [], []
            for lo, hi, m in pairs:  # one seed: no band
                lows.append(m if lo is None else lo)
                highs.append(m if hi is None else hi)
            out.add_trace(
                go.Scatter(
                    x=line["x"] + line["x"][::-1],
                    y=highs + lows[::-1],
                    fill="toself",
                    fillcolor=_rgba(color, 0.15),
                    line={"width": 0},
                    hoverinfo="skip",
                    showlegend=False,
                    legendgroup=line["label"],
                ),
                row=r,
                col=c,
            )
            out.add_trace(
                go.Scatter(
                    x=line["x"],
                    y=line["mean"],
                    name=f"{line['label']} (n={len(line['seeds'])})",
                    line={"color": color, "width": 2},
                    legendgroup=line["label"],
                    showlegend=i == 0,
                ),
                row=r,
                col=c,
            )
        if empty[i]:
            # An empty trace keeps the panel's axes; the note says why it is empty.
            out.add_trace(
                go.Scatter(x=[0, p["steps"]], y=[None, None], showlegend=False), row=r, col=c
            )
            sub = out.get_subplot(r, c)
            out.add_annotation(
                text="not run on this machine<br>(cost: see the report)",
                showarrow=False,
                xref="paper",
                yref="paper",
                x=sum(sub.xaxis.domain) / 2,
                y=sum(sub.yaxis.domain) / 2,
            )
        out.update_yaxes(range=[-0.02, 1.02], row=r, col=c)
        out.update_xaxes(title_text="env steps", range=[0, p["steps"]], row=r, col=c)
    out.update_yaxes(title_text=METRIC_NAMES.get(fig["metric"], fig["metric"]), col=1)
    out.update_layout(
        title={"text": fig["title"], "font": {"size": 14}},
        template="plotly_white",
        legend={"orientation": "h", "y": -0.12 if rows == 1 else -0.08},
        margin={"t": 80, "b": 90},
    )
    return out


def _episode_title(ep: int, cell: dict[str, Any], steps: int) -> str:
    if ep < 0:
        return f"after {_steps(steps)} steps"
    return f"episode {ep + 1}"


def heatmaps_figure(fig: dict[str, Any]) -> go.Figure:
    rows, episodes = fig["rows"], fig["episodes"]
    steps = fig["budgets"][0]["steps"]
    titles = [f"{row['label']}, {_episode_title(ep, {}, steps)}" for row in rows for ep in episodes]
    out = make_subplots(
        rows=len(rows),
        cols=len(episodes),
        subplot_titles=titles,
        horizontal_spacing=0.04,
        vertical_spacing=0.12,
    )
    for i, row in enumerate(rows):
        cells = {c["episode"]: c for c in row["cells"]}
        for j, ep in enumerate(episodes):
            cell = cells.get(ep)
            if not cell or cell.get("values") is None:
                continue
            x0, x1, y0, y1 = cell["extent"]
            ny, nx = cell["shape"]
            xs = [x0 + (x1 - x0) * k / (nx - 1) for k in range(nx)]
            ys = [y0 + (y1 - y0) * k / (ny - 1) for k in range(ny)]
            n = i * len(episodes) + j + 1
            out.add_trace(
                go.Heatmap(
                    x=xs,
                    y=ys,
                    z=cell["values"],
                    colorscale="Viridis",
                    showscale=False,
                    hovertemplate="x %{x:.3f}<br>y %{y:.3f}<br>σ %{z:.4f}<extra></extra>",
                ),
                row=i + 1,
                col=j + 1,
            )
            if cell.get("goal"):
                out.add_trace(
                    go.Scatter(
                        x=[cell["goal"][0]],
                        y=[cell["goal"][1]],
                        mode="markers",
                        marker={
                            "symbol": "x",
                            "size": 11,
                            "color": "#ef4444",
                            "line": {"width": 1, "color": "white"},
                        },
                        name="chosen goal",
                        showlegend=n == 1,
                    ),
                    row=i + 1,
                    col=j + 1,
                )
            if cell.get("initial_pos"):
                out.add_trace(
                    go.Scatter(
                        x=[cell["initial_pos"][0]],
                        y=[cell["initial_pos"][1]],
                        mode="markers",
                        marker={"symbol": "circle-open", "size": 9, "color": "white"},
                        name="gripper start",
                        showlegend=n == 1,
                    ),
                    row=i + 1,
                    col=j + 1,
                )
            if cell.get("obstacle"):
                ox0, ox1, oy0, oy1 = cell["obstacle"]
                out.add_shape(
                    type="rect",
                    x0=ox0,
                    x1=ox1,
                    y0=oy0,
                    y1=oy1,
                    line={"color": "#f97316", "width": 2},
                    row=i + 1,
                    col=j + 1,
                )
            out.update_xaxes(
                range=[x0, x1], showticklabels=i == len(rows) - 1, row=i + 1, col=j + 1
            )
            out.update_yaxes(
                range=[y0, y1],
                scaleanchor=f"x{n if n > 1 else ''}",
                showticklabels=j == 0,
                row=i + 1,
                col=j + 1,
            )
    out.update_annotations(font_size=11)
    out.update_layout(
        title={
            "text": fig["title"] + " (σ of Q over goals; seed shown: lowest finished)",
            "font": {"size": 14},
        },
        template="plotly_white",
        legend={"orientation": "h", "y": -0.08},
        margin={"t": 80, "b": 60},
    )
    return out


def plot(fig: dict[str, Any]) -> go.Figure | None:
    if fig["kind"] in ("curves", "panels"):
        return curves_figure(fig)
    if fig["kind"] == "heatmaps":
        return heatmaps_figure(fig)
    return None


def _size(fig: dict[str, Any]) -> tuple[int, int]:
    if fig["kind"] == "heatmaps":
        return max(1000, 230 * len(fig["episodes"]) + 80), 230 * len(fig["rows"]) + 150
    n = len(fig.get("panels", []))
    return (1100, 420 * math.ceil(n / 2) + 120) if n > 1 else (760, 480)


def write_pngs(figs: list[tuple[go.Figure, Path, tuple[int, int]]]) -> None:
    """All PNGs in one kaleido session (one chromium start)."""
    import plotly.io as pio

    os.environ.setdefault("BROWSER_PATH", "/usr/bin/chromium")
    if not figs:
        return
    pio.write_images(
        fig=[f for f, _, _ in figs],
        file=[p for _, p, _ in figs],
        width=[w for _, _, (w, _) in figs],
        height=[h for _, _, (_, h) in figs],
        scale=[1.5] * len(figs),
    )


# --------------------------------------------------------------------------- CSVs


def write_csvs(result: dict[str, Any], out: Path) -> list[Path]:
    """curves.csv (mean and CI band per point), claims.csv (per-seed values, CI, verdict)."""
    paths = [out / "curves.csv", out / "claims.csv", out / "heatmaps.csv"]
    with paths[0].open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(
            ["figure", "task", "steps", "line", "env_steps", "mean", "ci_low", "ci_high", "seeds"]
        )
        for fig in result["figures"]:
            for p in fig.get("panels", []):
                for line in p["lines"]:
                    for k, x in enumerate(line["x"]):
                        w.writerow(
                            [
                                fig["id"],
                                p["task"],
                                p["steps"],
                                line["label"],
                                int(x),
                                line["mean"][k],
                                _blank(line["low"][k]),
                                _blank(line["high"][k]),
                                line["n"][k],
                            ]
                        )
    with paths[1].open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(
            [
                "claim",
                "figure",
                "statistic",
                "select",
                "baseline",
                "task",
                "steps",
                "estimate",
                "ci_low",
                "ci_high",
                "n",
                "values_by_seed",
                "baseline_values_by_seed",
                "pair_verdict",
                "claim_verdict",
            ]
        )
        for c in result["claims"]:
            for p in c["pairs"]:
                w.writerow(
                    [
                        c["id"],
                        c["figure"],
                        c["statistic"],
                        p["select"],
                        p["baseline"] or "",
                        p["task"],
                        p["steps"],
                        _blank(p["estimate"]),
                        _blank(p["low"]),
                        _blank(p["high"]),
                        "/".join(str(n) for n in p["n"]),
                        " ".join(f"{k}:{v:.6g}" for k, v in p["values"].items()),
                        " ".join(f"{k}:{v:.6g}" for k, v in p["baseline_values"].items()),
                        p["verdict"],
                        c["verdict"],
                    ]
                )
    with paths[2].open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(
            [
                "figure",
                "row",
                "seed",
                "run_id",
                "episode",
                "grid_episode",
                "goal_x",
                "goal_y",
                "goal_percentile",
                "sigma_min",
                "sigma_max",
            ]
        )
        for fig in result["figures"]:
            for row in fig.get("rows", []):
                for cell in row["cells"]:
                    if cell.get("values") is None:
                        continue
                    flat = [v for r in cell["values"] for v in r if v is not None]
                    goal = cell.get("goal") or ["", ""]
                    w.writerow(
                        [
                            fig["id"],
                            row["label"],
                            row["seed"],
                            row["run_id"],
                            cell["episode"],
                            cell["grid_episode"],
                            goal[0],
                            goal[1],
                            _blank(cell["goal_percentile"]),
                            min(flat),
                            max(flat),
                        ]
                    )
    return paths


def _blank(v: Any) -> Any:
    return "" if v is None else v


# --------------------------------------------------------------------------- Markdown


def _fmt(v: float | None, digits: int = 3) -> str:
    return "–" if v is None else f"{v:.{digits}g}"


def _ci(p: dict[str, Any]) -> str:
    if p["low"] is None:
        return f"{_fmt(p['estimate'])} (no CI: n = {'/'.join(map(str, p['n']))})"
    return f"{_fmt(p['estimate'])} [{_fmt(p['low'])}, {_fmt(p['high'])}]"


def _claims_md(result: dict[str, Any], figure_id: str) -> list[str]:
    lines = []
    for c in result["claims"]:
        if c["figure"] != figure_id:
            continue
        lines += [
            f"**Claim `{c['id']}`**: {c['text']}  ",
            f"Statistic: `{c['statistic']}`"
            + (f" of {METRIC_NAMES.get(c['metric'], c['metric'])}" if c["metric"] else "")
            + (" (ratio of the means)" if c["ratio"] and c["pairs"][0]["baseline"] else "")
            + f". Rule (fixed before the runs): {c['rule']}.  ",
            f"**Verdict: {c['verdict']}**" + (f" ({c['reason']})" if c["reason"] else ""),
            "",
            "| select | vs | seeds | estimate [95% CI] | pair verdict |",
            "| --- | --- | ---: | --- | --- |",
        ]
        for p in c["pairs"]:
            n = "/".join(str(x) for x in p["n"])
            lines.append(
                f"| {p['select']} | {p['baseline'] or '(value ' + _fmt(c['reference']) + ')'} "
                f"| {n} | {_ci(p)} | {p['verdict']} |"
            )
        lines.append("")
    return lines


DOCS = Path(__file__).resolve().parents[2] / "docs"
#: Rows of the critic benchmark (first table: one torch thread, wall clock) quoted in Table I.
BENCH_ROWS = (
    "| Training step, B=256 (1 pass",
    "| Whole DDPG update (target",
    "| Candidate scoring",
)


def _doc_section(path: Path, heading: str | None, starts: tuple[str, ...] = ()) -> list[str]:
    """The first Markdown table after ``heading`` (rows starting with ``starts``) and the
    document's ``Command:`` line; [] when the document is missing or has no such table."""
    if not path.is_file():
        return []
    text = path.read_text(encoding="utf-8").splitlines()
    command = next((ln[len("Command:") :].strip() for ln in text if ln.startswith("Command:")), "")
    start = next(
        (i for i, ln in enumerate(text) if heading is None or ln.startswith(heading)), None
    )
    if start is None:
        return []
    table: list[str] = []
    for ln in text[start:]:
        if ln.startswith("|"):
            table.append(ln)
        elif table:
            break
    if starts:
        table = table[:2] + [ln for ln in table[2:] if ln.startswith(starts)]
    if len(table) < 3:
        return []
    return [f"From `{path.relative_to(DOCS.parent)}` (command {command}):", "", *table, ""]


def bench_md() -> list[str]:
    """Table I's measurements from ``ugarl bench`` (docs/benchmarks_*.md), quoted as written."""
    lines = _doc_section(DOCS / "benchmarks_train.md", "### Whole-run wall time")
    lines += _doc_section(
        DOCS / "benchmarks_critics.md", "## torch.set_num_threads(1): wall", BENCH_ROWS
    )
    if not lines:
        return ["(docs/benchmarks_train.md and docs/benchmarks_critics.md hold no tables here.)"]
    return lines


def _table_md(fig: dict[str, Any]) -> list[str]:
    t = fig["table"]
    lines = [
        "Measured by the study's own runs (median over the finished seeds, on the shared "
        "machine: other work ran beside them, so these times are upper bounds):",
        "",
        "| critic | seeds | median wall time (s) | ratio to NN | paper (min) | paper ratio |",
        "| --- | ---: | ---: | ---: | ---: | ---: |",
    ]

    def times(v: float | None) -> str:
        return "–" if v is None else f"{v:.2f}x"

    for r in t["rows"]:
        paper, ratio = _fmt(r["paper_minutes"], 3), times(r["paper_ratio"])
        if r["critic"] == "ensemble" and r["paper_minutes"] is not None:
            paper, ratio = "> " + paper, "> " + ratio  # the paper gives a lower bound
        lines.append(
            f"| {r['label']} | {len(r['seconds'])} | {_fmt(r['median_seconds'], 3)} "
            f"| {times(r['ratio'])} | {paper} | {ratio} |"
        )
    if t.get("paper_note"):
        lines += ["", f"({t['paper_note']})"]
    lines += [
        "",
        "The benchmarks of `ugarl bench` on a quiet machine, next to the paper's ratios "
        "(NN 1x, MC Dropout ~1.3x, Deep Ensemble > 5x):",
        "",
    ]
    return lines + bench_md()


def _not_run_md(study: Study, result: dict[str, Any]) -> list[str]:
    prog = result["progress"]
    lines = ["## What did not run here, and what it would cost", ""]
    if prog["unfinished"]:
        lines += [
            "Submitted but not finished when the report was written (their figures use the "
            "seeds that did finish; statistics only finished runs):",
            "",
            "| task | line | status | seeds |",
            "| --- | --- | --- | --- |",
            *(
                f"| {u['task']} | {u['line']} | {u['status']} | {', '.join(map(str, u['seeds']))} |"
                for u in prog["unfinished"]
            ),
            "",
        ]
    if not prog["missing"]:
        return [*lines, "Every run of the study was submitted.", ""]
    cost = study.cost
    lines.append(
        f"{prog['missing']} runs of the study were not submitted to this machine (2 cores, "
        "shared with the other work of the session)."
    )
    if cost is not None:
        factors = ", ".join(f"{k} {v:g}x" for k, v in cost.critic_factor.items())
        lines += [
            f"Priced from a measured run: {cost.task} / {cost.critic}, {_steps(cost.steps)} "
            f"steps in {cost.seconds:,.0f} s using {cost.cores} cores; other critics scale by "
            f"their measured wall-time ratio ({factors}), budgets linearly in steps.",
            "",
            "| task | steps per run | runs (critic: count) | wall hours | CPU-hours |",
            "| --- | ---: | --- | ---: | ---: |",
        ]
        for task, t in sorted(prog["missing_by_task"].items()):
            crit = ", ".join(f"{k}: {v}" for k, v in t["critics"].items())
            lines.append(
                f"| {task} | {_steps(t['steps'])} | {t['runs']} ({crit}) "
                f"| {t['wall_hours']:.1f} | {t['cpu_hours']:.1f} |"
            )
        lines += [
            f"| **total** | | {prog['missing']} | {prog['missing_wall_hours']:.1f} "
            f"| {prog['missing_cpu_hours']:.1f} |",
            "",
        ]
    lines += [
        "The same command runs them on a larger machine or a cluster: point "
        f"`ugarl study run {study.name} --api URL` at a service with more workers (local "
        "worker processes, remote `ugarl worker`s or the cluster executor); it submits "
        "exactly the missing runs, and `ugarl study report` then fills these figures and "
        "decides their claims with the rules above.",
        "",
    ]
    return lines


def _versions_md(versions: dict[str, int]) -> str:
    """Which code trained the finished runs (``git describe`` at each run's claim)."""
    if not versions:
        return "Code: no finished run yet."
    listed = ", ".join(f"`{v}` ({n} run{'s' if n != 1 else ''})" for v, n in versions.items())
    more = (
        " Runs of different versions are pooled; `git diff` between them shows whether the "
        "learning core (`worker/core/`) changed."
        if len(versions) > 1
        else ""
    )
    return f"Code that trained the finished runs: {listed}.{more}"


def markdown(study: Study, result: dict[str, Any], api: str | None, extra: str = "") -> str:
    prog = result["progress"]
    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    machine = (
        f"Machine at report time: {os.cpu_count()} cores, load average (1, 5, 15 min) {load}; "
        "the runs shared it with the session's other work, so wall times (Table I, "
        "`fig4-ensemble-cost`) are upper bounds and their ratios noisier than a benchmark's."
    )
    lines = [
        f"# Reproduction: {study.title}",
        "",
        f"Generated {now} by `ugarl study report {study.name}"
        + (f" --api {api}" if api else "")
        + "` from the runs stored by the service; every number below is recomputed from "
        "`data/` (the runs, their evaluations and the grids read) by "
        f"`ugarl study report {study.name} --from <this folder>/data --out <folder>`.",
        "",
        f"Runs: **{prog['done']} of {prog['total']} finished** "
        f"({prog['counts']['running']} running, {prog['counts']['queued']} queued, "
        f"{prog['counts']['failed']} failed, {prog['missing']} not submitted). "
        f"Seeds wanted: {', '.join(map(str, result['seeds']))}. Statistics use finished runs "
        "only; curves also draw runs still training, point by point over the seeds that reached "
        "that point. Intervals: 95% percentile bootstrap over seeds (`scipy.stats.bootstrap`, "
        "9,999 resamples; two groups resampled independently). With 5 seeds such intervals "
        "are narrow-ish (the percentile bootstrap under-covers at small n), so a verdict "
        "'holds' means the interval excludes the reference, not a 95% guarantee.",
        "",
        _versions_md(prog["code_versions"]),
        "",
        machine,
        "",
        "## Verdicts",
        "",
        "| claim | figure | verdict | statistic | estimate [95% CI] |",
        "| --- | --- | --- | --- | --- |",
    ]
    for c in result["claims"]:
        est = "; ".join(
            (f"{p['select']} vs {p['baseline']}: " if p["baseline"] else f"{p['select']}: ")
            + _ci(p)
            for p in c["pairs"]
        )
        lines.append(
            f"| `{c['id']}` | {c['figure']} | **{c['verdict']}** | {c['statistic']} | {est} |"
        )
    lines.append("")
    for fig in result["figures"]:
        lines += [f"## {fig['title']}", ""]
        budgets = ", ".join(f"{b['task']} {_steps(b['steps'])} steps" for b in fig["budgets"])
        lines.append(
            f"Budget: {budgets}. Runs used: {fig['runs_finished']} of {fig['runs_total']} "
            f"finished; seeds with a finished run: "
            f"{', '.join(map(str, fig['seeds_finished'])) or 'none'}."
        )
        if fig["kind"] in ("curves", "panels"):
            for p in fig["panels"]:
                per = ", ".join(
                    f"{ln['label']} {ln['finished']}/{len(result['seeds'])}" for ln in p["lines"]
                )
                lines.append(
                    f"- {p['task']} ({_steps(p['steps'])} steps"
                    + (f", moving average over {p['smooth']} episodes" if p["smooth"] else "")
                    + f"): finished seeds per line: {per}."
                )
        if fig["kind"] == "heatmaps":
            for row in fig["rows"]:
                pct = [
                    f"ep. {c['episode'] + 1 if c['episode'] >= 0 else 'last'}: "
                    f"{_fmt(c.get('goal_percentile'), 2)}"
                    for c in row["cells"]
                    if c.get("values") is not None
                ]
                if row["run_id"] is None:
                    lines.append(f"- {row['label']}: no run has results yet.")
                    continue
                lines.append(
                    f"- {row['label']}: seed {row['seed']} (run #{row['run_id']}); "
                    f"chosen goal's σ percentile in its grid: {', '.join(pct) or '–'}."
                )
        lines.append("")
        if fig.get("note"):
            lines += [fig["note"].strip(), ""]
        if fig.get("png"):
            lines += [f"![{fig['id']}]({fig['png']})", ""]
        if fig["kind"] == "table":
            lines += [*_table_md(fig), ""]
        lines += _claims_md(result, fig["id"])
    lines += _not_run_md(study, result)
    if extra:
        lines += [extra.rstrip(), ""]
    lines += [
        "## Files",
        "",
        "- `curves.csv`: every curve drawn (mean and 95% CI band per evaluation point).",
        "- `claims.csv`: every claim's per-seed values, estimate, interval and verdict.",
        "- `heatmaps.csv`: the heatmap cells drawn (run, episode, chosen goal, percentile).",
        "- `data/`: the runs, evaluations and grids the report read (input of `--from`).",
        "",
    ]
    return "\n".join(lines)


def write_report(
    study: Study,
    result: dict[str, Any],
    out: Path,
    api: str | None = None,
    recorded: Any = None,
    extra: str = "",
) -> Path:
    """Write report.md, the PNGs, the CSVs (and ``data/`` from a RecordingSource)."""
    out.mkdir(parents=True, exist_ok=True)
    pngs = []
    for fig in result["figures"]:
        pf = plot(fig)
        if pf is not None:
            name = f"{fig['id']}.png"
            fig["png"] = name
            pngs.append((pf, out / name, _size(fig)))
    write_pngs(pngs)
    write_csvs(result, out)
    if recorded is not None:
        recorded.save(out / "data")
    path = out / "report.md"
    path.write_text(markdown(study, result, api, extra), encoding="utf-8")
    return path
