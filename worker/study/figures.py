"""The study's figures as Plotly objects, and their PNG export (kaleido through Debian's
chromium, offline, all in one session).

Conventions a reviewer can check on every figure: axis titles with units; one legend per
panel giving each line's n (seeds drawn; lines without a run are named in its title); a panel
whose curves saturate early gets an early-phase companion over the first quarter of its
budget; heatmaps share one colour scale
per figure with a colour bar, and mark the gripper's start (blue dot, as in the paper's
Fig. 3) and the chosen goal (red cross), both outlined so they show on any colour.
"""

from __future__ import annotations

import csv
import math
import os
import textwrap
from pathlib import Path
from typing import Any

import numpy as np
import plotly.graph_objects as go
from plotly.subplots import make_subplots

from worker.study.results import full_points
from worker.study.stats import reaches

PALETTE = ["#2563eb", "#dc2626", "#16a34a", "#9333ea", "#ea580c", "#0891b2", "#ca8a04"]
METRIC_NAMES = {"test_success": "test success", "safe_success": "safe success"}
START_COLOUR, GOAL_COLOUR, OBSTACLE_COLOUR = "#1d4ed8", "#ef4444", "#111111"
#: A panel gets an early-phase companion when a line's mean reaches this before half the budget.
SATURATED = 0.95


def _rgba(hex_color: str, alpha: float) -> str:
    h = hex_color.lstrip("#")
    r, g, b = (int(h[i : i + 2], 16) for i in (0, 2, 4))
    return f"rgba({r},{g},{b},{alpha})"


def _steps(n: float) -> str:
    return f"{int(n):,}"


def _seed_list(seeds: list[int]) -> str:
    if not seeds:
        return "none"
    if seeds == list(range(seeds[0], seeds[-1] + 1)) and len(seeds) > 2:
        return f"{seeds[0]}-{seeds[-1]}"
    return ", ".join(map(str, seeds))


# --------------------------------------------------------------------------- curves


def saturates(panel: dict[str, Any]) -> bool:
    """Whether a line's mean over all its seeds reaches :data:`SATURATED` before half of the
    panel's budget (a point that a run still training has not reached does not count)."""
    return any(
        m is not None and reaches(m, SATURATED) and x < panel["steps"] / 2
        for line in panel["lines"]
        for x, m in full_points(line)
    )


def _views(panels: list[dict[str, Any]]) -> list[tuple[dict[str, Any], float, str]]:
    """(panel, x range end, title suffix): each panel, and its first quarter if it saturates."""
    out = []
    for p in panels:
        out.append((p, float(p["steps"]), ""))
        if saturates(p):
            out.append((p, p["steps"] / 4, "first quarter"))
    return out


#: A legend row's height as a share of a panel's (title rows count too).
LEGEND_ROW = 0.065
#: A character's width at the legend's font (10 px) as a share of a panel's width (445 px of
#: the 1,150 px export), measured on fig. 4; an entry's sample line is about 5 characters.
LEGEND_CHAR = 0.013
LEGEND_SAMPLE_CHARS = 5
#: The longest row of a legend title's list of lines without a run, in characters.
LEGEND_ROW_CHARS = 32


def _legend_rows(panel: dict[str, Any]) -> list[str]:
    """The legend's rows as drawn: its title rows, then an entry per line with a run."""
    entries = [" " * LEGEND_SAMPLE_CHARS + line["legend"] for line in panel["lines"] if line["x"]]
    return legend_title(panel).split("<br>") + entries


def legend_place(panel: dict[str, Any], x_end: float) -> float:
    """Where the legend sits on the panel's right edge (0 bottom, 0.5 middle, 1 top): the place
    its box covers the fewest points of the mean curves under it (its width is estimated
    from its longest row)."""
    rows = _legend_rows(panel)
    height = min(1.0, LEGEND_ROW * len(rows) + 0.03)
    width = min(1.0, LEGEND_CHAR * max(len(row) for row in rows))
    points = [
        y
        for line in panel["lines"]
        if line["x"]
        for x, y in zip(line["x"], line["mean"], strict=True)
        if y is not None and x >= (1 - width) * x_end
    ]

    def covered(where: float) -> int:
        low = where * (1 - height)
        return sum(low <= y <= low + height for y in points)

    return min((0.0, 0.5, 1.0), key=covered)  # ties: the lowest place


def _absent_words(labels: list[str]) -> list[str]:
    """The labels as words to wrap, those that differ only after their last '=' written with
    their prefix once: 'MC Dropout p=0.05', '0.1', '0.3'."""
    groups: dict[str, list[str]] = {}
    for label in labels:
        head, eq, value = label.rpartition("=")
        if eq and " " not in value:
            groups.setdefault(head + eq, []).append(value)
        else:
            groups.setdefault(label, [])
    words = []
    for key, values in groups.items():
        words += [key + values[0], *values[1:]] if values else [key]
    return words


def legend_title(panel: dict[str, Any]) -> str:
    """The legend's title, naming the lines without a run here (their n is 0) in rows of at most
    :data:`LEGEND_ROW_CHARS` characters, so that the box stays narrow."""
    absent = [line["label"] for line in panel["lines"] if not line["x"]]
    title = "mean, 95% t-band; n = seeds"
    if not absent or len(absent) == len(panel["lines"]):
        return title
    rows = ["no run here (n=0):"]
    words = _absent_words(absent)
    row = ""
    for i, word in enumerate(words):
        word += "," if i < len(words) - 1 else ""
        if row and len(row) + 1 + len(word) > LEGEND_ROW_CHARS:
            rows.append(row)
            row = word
        else:
            row = f"{row} {word}" if row else word
    rows.append(row)
    return "<br>".join([title, *rows])


def _panel_title(p: dict[str, Any], suffix: str) -> str:
    drawn = sorted({s for line in p["lines"] for s in line["seeds"]})
    submitted = sum(line["submitted"] for line in p["lines"])
    wanted = sum(len(line.get("wanted", [])) for line in p["lines"])
    if drawn:
        phase = "registered runs" if p.get("phase") == "confirmatory" else "before registration"
        note = f"seed{'s' if len(drawn) > 1 else ''} {_seed_list(drawn)}, {phase}"
    elif submitted:
        note = "queued, no result yet"
    elif wanted:
        note = "registered, not run yet"
    else:
        note = "not registered to run"
    head = f"{p['task']}, {_steps(p['steps'])} steps"
    if p.get("smooth"):
        note += f"; moving average over {p['smooth']} episodes"
    if suffix:
        head = f"{p['task']}, {suffix} (0-{_steps(p['steps'] / 4)} steps; lines as on its left)"
    return f"{head}<br><span style='font-size:11px'>{note}</span>"


def curves_figure(fig: dict[str, Any]) -> go.Figure:
    views = _views(fig["panels"])
    cols = 2 if len(views) > 1 else 1
    rows = math.ceil(len(views) / cols)
    out = make_subplots(
        rows=rows,
        cols=cols,
        subplot_titles=[_panel_title(p, s) for p, _, s in views],
        horizontal_spacing=0.1,
        vertical_spacing=0.16 if rows > 1 else 0.1,
    )
    metric = METRIC_NAMES.get(fig["metric"], fig["metric"] or "success")
    for i, (p, x_end, suffix) in enumerate(views):
        r, c = i // cols + 1, i % cols + 1
        legend = "legend" if i == 0 else f"legend{i + 1}"
        early = bool(suffix)  # the same lines as the panel before it: no second legend
        for j, line in enumerate(p["lines"]):
            color = PALETTE[j % len(PALETTE)]
            name = line["legend"]
            if not line["x"]:
                continue  # named in the legend's title as not run here (n = 0)
            # A success band is drawn within [0, 1] (the CSV keeps the t-interval as computed).
            lows = [
                m if lo is None else max(0.0, lo)
                for lo, m in zip(line["low"], line["mean"], strict=True)
            ]
            highs = [
                m if hi is None else min(1.0, hi)
                for hi, m in zip(line["high"], line["mean"], strict=True)
            ]
            out.add_trace(
                go.Scatter(
                    x=line["x"] + line["x"][::-1],
                    y=highs + lows[::-1],
                    fill="toself",
                    fillcolor=_rgba(color, 0.13),
                    line={"width": 0},
                    hoverinfo="skip",
                    showlegend=False,
                    legend=legend,
                ),
                row=r,
                col=c,
            )
            out.add_trace(
                go.Scatter(
                    x=line["x"],
                    y=line["mean"],
                    name=name,
                    line={"color": color, "width": 2},
                    legend=legend,
                    mode="lines",
                    showlegend=not early,
                ),
                row=r,
                col=c,
            )
        if not any(line["x"] for line in p["lines"]):
            # Nothing to draw: an empty trace keeps the panel's axes.
            out.add_trace(
                go.Scatter(x=[None], y=[None], showlegend=False, hoverinfo="skip"), row=r, col=c
            )
            sub = out.get_subplot(r, c)
            out.add_annotation(
                text="no run here<br>(see the report's list of runs to launch)",
                showarrow=False,
                xref="paper",
                yref="paper",
                x=sum(sub.xaxis.domain) / 2,
                y=sub.yaxis.domain[0] + 0.85 * (sub.yaxis.domain[1] - sub.yaxis.domain[0]),
                font={"size": 11, "color": "#6b7280"},
            )
        out.update_yaxes(title_text=metric, range=[-0.02, 1.02], row=r, col=c)
        out.update_xaxes(title_text="env steps", range=[0, x_end], row=r, col=c)
        sub = out.get_subplot(r, c)
        if early:
            continue
        where = legend_place(p, x_end)
        out.update_layout(
            {
                legend: {
                    "x": sub.xaxis.domain[1],
                    "y": sub.yaxis.domain[0] + where * (sub.yaxis.domain[1] - sub.yaxis.domain[0]),
                    "xanchor": "right",
                    "yanchor": {0.0: "bottom", 0.5: "middle", 1.0: "top"}[where],
                    "bgcolor": "rgba(255,255,255,0.8)",
                    "font": {"size": 10},
                    "title": {"text": legend_title(p)},
                }
            }
        )
    out.update_annotations(font_size=12)
    title = _wrap_title(fig["title"], _size(fig)[0])
    out.update_layout(
        title={"text": title, "font": {"size": 14}},
        template="plotly_white",
        margin={"t": 110 + 20 * title.count("<br>"), "b": 60},
    )
    return out


#: A figure title's character width at 14 px, in px (Open Sans averages about 0.55 em).
TITLE_CHAR_PX = 7.7


def _wrap_title(title: str, width_px: int) -> str:
    """The title in rows that fit the figure's width (less its side margins), so a long one
    is not cut off at the right edge."""
    chars = int((width_px - 120) / TITLE_CHAR_PX)
    return "<br>".join(textwrap.wrap(title, chars)) or title


# --------------------------------------------------------------------------- heatmaps


def _episode_title(ep: int, steps: int) -> str:
    return f"after {_steps(steps)} steps" if ep < 0 else f"episode {ep + 1}"


def _colour_range(rows: list[dict[str, Any]]) -> tuple[float, float] | None:
    vals = [
        v
        for row in rows
        for cell in row["cells"]
        if cell.get("values") is not None
        for r in cell["values"]
        for v in r
        if v is not None
    ]
    return (min(vals), max(vals)) if vals else None


def heatmaps_figure(fig: dict[str, Any]) -> go.Figure:
    rows, episodes = fig["rows"], fig["episodes"]
    steps = fig["budgets"][0]["steps"]
    titles = []
    for row in rows:
        seed = "" if row["seed"] is None else f" (seed {row['seed']})"
        for ep in episodes:
            titles.append(f"{row['label']}{seed}<br>{_episode_title(ep, steps)}")
    out = make_subplots(
        rows=len(rows),
        cols=len(episodes),
        subplot_titles=titles,
        horizontal_spacing=0.03,
        vertical_spacing=0.14,
    )
    zrange = _colour_range(rows)
    shown: set[str] = set()
    for i, row in enumerate(rows):
        cells = {c["episode"]: c for c in row["cells"]}
        for j, ep in enumerate(episodes):
            cell = cells.get(ep)
            r, c = i + 1, j + 1
            if not cell or cell.get("values") is None:
                sub = out.get_subplot(r, c)
                out.add_annotation(
                    text="no run yet",
                    showarrow=False,
                    xref="paper",
                    yref="paper",
                    x=sum(sub.xaxis.domain) / 2,
                    y=sum(sub.yaxis.domain) / 2,
                    font={"size": 11, "color": "#6b7280"},
                )
                out.update_xaxes(showticklabels=False, showgrid=False, row=r, col=c)
                out.update_yaxes(showticklabels=False, showgrid=False, row=r, col=c)
                continue
            x0, x1, y0, y1 = cell["extent"]
            ny, nx = cell["shape"]
            first = not shown
            out.add_trace(
                go.Heatmap(
                    x=np.linspace(x0, x1, nx).tolist(),
                    y=np.linspace(y0, y1, ny).tolist(),
                    z=cell["values"],
                    colorscale="Viridis",
                    zmin=None if zrange is None else zrange[0],
                    zmax=None if zrange is None else zrange[1],
                    showscale=first,
                    colorbar={"title": {"text": "σ of Q", "side": "right"}, "len": 0.8},
                    hovertemplate="x %{x:.3f} m<br>y %{y:.3f} m<br>σ %{z:.4f}<extra></extra>",
                ),
                row=r,
                col=c,
            )
            shown.add("heat")
            if cell.get("obstacle"):
                ox0, ox1, oy0, oy1 = cell["obstacle"]
                for width, colour in ((5, "white"), (2, OBSTACLE_COLOUR)):
                    out.add_shape(
                        type="rect",
                        x0=ox0,
                        x1=ox1,
                        y0=oy0,
                        y1=oy1,
                        line={"color": colour, "width": width},
                        row=r,
                        col=c,
                    )
                if "obstacle" not in shown:
                    shown.add("obstacle")
                    out.add_trace(
                        go.Scatter(
                            x=[None], y=[None], mode="markers", name="obstacle footprint",
                            marker={"symbol": "square-open", "size": 12,
                                    "color": OBSTACLE_COLOUR, "line": {"width": 2}},
                        ),
                        row=r,
                        col=c,
                    )  # fmt: skip
            for key, name, marker in (
                (
                    "initial_pos",
                    "gripper start",
                    {"symbol": "circle", "size": 11, "color": START_COLOUR,
                     "line": {"width": 2, "color": "white"}},
                ),
                (
                    "goal",
                    "chosen goal",
                    {"symbol": "x", "size": 13, "color": GOAL_COLOUR,
                     "line": {"width": 1.5, "color": "white"}},
                ),
            ):  # fmt: skip
                if cell.get(key):
                    out.add_trace(
                        go.Scatter(
                            x=[cell[key][0]],
                            y=[cell[key][1]],
                            mode="markers",
                            marker=marker,
                            name=name,
                            showlegend=name not in shown,
                        ),
                        row=r,
                        col=c,
                    )
                    shown.add(name)
            n = (i * len(episodes) + j) + 1
            out.update_xaxes(
                range=[x0, x1],
                constrain="domain",
                showticklabels=i == len(rows) - 1,
                title_text="x (m)" if i == len(rows) - 1 else None,
                row=r,
                col=c,
            )
            out.update_yaxes(
                range=[y0, y1],
                constrain="domain",
                scaleanchor=f"x{n if n > 1 else ''}",
                showticklabels=j == 0,
                title_text="y (m)" if j == 0 else None,
                row=r,
                col=c,
            )
    out.update_annotations(font_size=11)
    scale = "" if zrange is None else f"; one colour scale, σ {zrange[0]:.3g} to {zrange[1]:.3g}"
    out.update_layout(
        title={
            "text": fig["title"] + f"<br><span style='font-size:12px'>σ of Q over goals at the "
            f"episode's reset; one seed per row (the lowest finished){scale}</span>",
            "font": {"size": 14},
        },
        template="plotly_white",
        legend={"orientation": "h", "y": -0.1, "x": 0},
        margin={"t": 100, "b": 80},
    )
    return out


# --------------------------------------------------------------------------- reference


def _moving(y: list[float], window: int) -> list[float]:
    a = np.asarray(y, dtype=np.float64)
    c = np.cumsum(np.insert(a, 0, 0.0))
    idx = np.arange(1, len(a) + 1)
    lo = np.maximum(idx - window, 0)
    return ((c[idx] - c[lo]) / (idx - lo)).tolist()


def reference_figure(path: Path, window: int = 10) -> go.Figure | None:
    """Push against the reference DDPG+HER (``reference/*-vs-ours.csv``), both read the same
    way: test success of 10 episodes at the reference's epoch ends (every 5,000 steps), the
    same trailing mean of ``window`` epochs, seed 0 and one worker each, ends marked."""
    if not path.is_file():
        return None
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.DictReader(f))
    ours_col = next((k for k in rows[0] if k.endswith("(same step)")), None)
    if ours_col is None:
        return None
    series = {
        "reference DDPG+HER (TianhongDai/hindsight-experience-replay)": ("reference", "#111111"),
        "ugarl NN": (ours_col, PALETTE[0]),
    }
    out = go.Figure()
    for name, (col, colour) in series.items():
        pts = [(float(r["env_steps"]), float(r[col])) for r in rows if r.get(col)]
        if not pts:
            continue
        x, y = (list(v) for v in zip(*pts, strict=True))
        out.add_scatter(
            x=x, y=y, mode="markers", marker={"size": 3, "color": _rgba(colour, 0.35)},
            name=f"{name}: each epoch (10 test episodes)", showlegend=True,
        )  # fmt: skip
        out.add_scatter(
            x=x,
            y=_moving(y, window),
            mode="lines",
            line={"color": colour, "width": 2.5},
            name=f"{name}: mean of the last {window} epochs",
        )
        out.add_vline(x=x[-1], line={"color": colour, "dash": "dot", "width": 1})
        out.add_annotation(
            x=x[-1], y=1.04, text=f"ends at {_steps(x[-1])}", showarrow=False,
            font={"size": 10, "color": colour}, xanchor="right" if colour == "#111111" else "left",
        )  # fmt: skip
    out.update_layout(
        title={
            "text": "Push: ugarl's DDPG+HER (NN critic) against a reference implementation"
            "<br><span style='font-size:12px'>seed 0 each, one worker each, the same "
            "hyper-parameters; both read at the reference's epoch ends and smoothed alike</span>",
            "font": {"size": 14},
        },
        template="plotly_white",
        xaxis={"title": {"text": "env steps"}, "range": [0, 1_090_000]},
        yaxis={"title": {"text": "test success"}, "range": [-0.02, 1.08]},
        legend={"orientation": "h", "y": -0.2, "x": 0, "font": {"size": 10}},
        margin={"t": 90, "b": 110},
    )
    return out


# --------------------------------------------------------------------------- export


def plot(fig: dict[str, Any]) -> go.Figure | None:
    if fig["kind"] in ("curves", "panels"):
        return curves_figure(fig)
    if fig["kind"] == "heatmaps":
        return heatmaps_figure(fig)
    return None


def _size(fig: dict[str, Any]) -> tuple[int, int]:
    if fig["kind"] == "heatmaps":
        return max(1000, 240 * len(fig["episodes"]) + 160), 250 * len(fig["rows"]) + 200
    n = len(_views(fig.get("panels", [])))
    return (1150, 400 * math.ceil(n / 2) + 150) if n > 1 else (800, 520)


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
