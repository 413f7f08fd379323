"""The report's figures and sections, built from the committed snapshot (docs/reproduction/data):
one colour scale with a colour bar per heatmap figure, fixed axis ranges, visible markers,
per-panel legends with n, early-phase panels where curves saturate, and the section hook."""

from __future__ import annotations

from functools import cache
from pathlib import Path
from typing import Any

import pytest

from worker.study import figures
from worker.study.load import load_study
from worker.study.registration import RegistrationCommit
from worker.study.results import compute, legend_name
from worker.study.source import CsvSource
from worker.study.text import _verdict_cell, markdown

DATA = Path(__file__).resolve().parents[3] / "docs" / "reproduction" / "data"
NONE = RegistrationCommit("paired-holm-2026-12-20b", None, None, "not in this test")


@cache
def _result() -> dict[str, Any]:
    study = load_study("paper")
    return compute(study, CsvSource(DATA), only=["fig3a", "fig4", "fig5a"], registration=NONE)


def _fig(fid: str) -> dict[str, Any]:
    return next(f for f in _result()["figures"] if f["id"] == fid)


@pytest.mark.slow
def test_heatmaps_share_one_colour_scale_with_a_colour_bar() -> None:
    for fid in ("fig3a", "fig5a"):
        out = figures.heatmaps_figure(_fig(fid))
        heat = [t for t in out.data if t.type == "heatmap"]
        assert len({(t.zmin, t.zmax) for t in heat}) == 1 and heat[0].zmin < heat[0].zmax
        assert [t.showscale for t in heat].count(True) == 1
        cells = [c for row in _fig(fid)["rows"] for c in row["cells"] if c.get("values")]
        lo = min(v for c in cells for r in c["values"] for v in r)
        assert heat[0].zmin == lo
        # The start marker is filled blue with a white outline, not white on white.
        start = next(t for t in out.data if t.name == "gripper start")
        assert start.marker.color == figures.START_COLOUR and start.marker.line.color == "white"


def test_fig5a_axes_span_the_grid_and_carry_units() -> None:
    out = figures.heatmaps_figure(_fig("fig5a"))
    cell = next(c for c in _fig("fig5a")["rows"][0]["cells"] if c.get("values"))
    x0, x1 = cell["extent"][:2]
    assert tuple(out.layout.xaxis.range) == (x0, x1) and out.layout.xaxis.constrain == "domain"
    titles = {ax.title.text for ax in (out.layout.xaxis5, out.layout.yaxis)}  # 3 rows x 2
    assert titles == {"x (m)", "y (m)"}


def test_curves_have_a_legend_per_panel_with_n_and_an_early_panel_where_they_saturate() -> None:
    fig4 = _fig("fig4")
    out = figures.curves_figure(fig4)
    titles = [a.text for a in out.layout.annotations]
    assert any(t.startswith("reach, first quarter") for t in titles)  # Reach saturates
    assert not any(t.startswith("push, first quarter") for t in titles)
    push_names = {t.name for t in out.data if t.legend == "legend3" and t.showlegend is not False}
    assert push_names == {"NN (n=1)"}  # the lines without a run are named in the title
    title = out.layout.legend3.title.text
    assert "no run here (n=0):" in title and "NN" not in title
    assert "MC Dropout p=0.05, 0.1, 0.2,<br>0.3, 0.5" in title  # the rates' prefix once
    assert max(len(row) for row in title.split("<br>")) <= figures.LEGEND_ROW_CHARS
    reach_names = {t.name for t in out.data if t.legend is None or t.legend == "legend"}
    assert "NN (n=5)" in reach_names
    assert out.layout.xaxis2.range == (0, 2500)


def test_sections_follow_their_figure() -> None:
    study = load_study("paper")

    def table(study: Any, result: dict[str, Any]) -> list[str]:
        return ["## Table I (extra)", ""]

    md = markdown(study, _result(), None, sections=[("fig4", table), ("", table)])
    first = md.index("## Table I (extra)")
    assert md.index("## Fig. 4") < first < md.index("## Fig. 5a")
    assert md.count("## Table I (extra)") == 2


def test_the_verdict_table_says_one_pair_is_not_none() -> None:
    """A claim with one pair reads 'n = 1', not 'no registered run yet' (Push at seed 5)."""
    reason = "no confirmatory result yet: fewer than 2 pairs of the registered seeds (5) ran"

    def cell(v: str, n: int, p_holm: float | None, why: str | None) -> str:
        return _verdict_cell({"verdict": v, "n": n, "p_holm": p_holm, "reason": why})

    assert cell("inconclusive", 1, None, reason) == "**inconclusive** (n = 1: one pair, no test)"
    assert "no registered run yet" in cell("inconclusive", 0, None, reason)
    assert cell("holds", 5, 0.01, None) == "**holds** (n = 5, Holm p 0.01)"


def test_a_legend_says_where_n_falls_when_a_run_stops_short() -> None:
    line = {
        "label": "NN",
        "seeds": [5, 6],
        "x": [1e5, 2e5, 3e5, 4e5],
        "mean": [0.1, 0.2, 0.3, 0.4],
        "n": [2, 2, 1, 1],
    }
    assert legend_name(line) == "NN (n=2 to 200,000 steps, then 1)"
    assert legend_name({**line, "n": [2, 2, 2, 2]}) == "NN (n=2)"
    assert legend_name({**line, "n": [2, 1, 2, 2]}) == "NN (n=2; 1 at 1 of 4 points)"
    assert legend_name({**line, "seeds": [5], "n": [1, 1, 1, 1]}) == "NN (n=1)"
    assert legend_name({**line, "seeds": [], "x": [], "mean": [], "n": []}) == "NN (n=0)"


def test_a_legend_sits_where_it_covers_the_fewest_curve_points() -> None:
    xs = [float(x) for x in range(0, 1001, 100)]

    def panel(*levels: float) -> dict[str, Any]:
        lines = [
            {"label": f"L{i}", "legend": f"L{i} (n=1)", "x": xs, "mean": [y] * len(xs)}
            for i, y in enumerate(levels)
        ]
        return {"lines": [*lines, {"label": "none", "legend": "none (n=0)", "x": [], "mean": []}]}

    assert figures.legend_place(panel(1.0, 0.1), 1000) == 0.5  # learnt and at chance
    assert figures.legend_place(panel(0.7, 0.85), 1000) == 0.0  # the obstacle tasks
    assert figures.legend_place(panel(0.05, 0.45), 1000) == 1.0  # nothing learns well
    # Only the right part of the panel counts: an early dip under the box does not.
    dip = panel(1.0)
    dip["lines"][0]["mean"] = [0.1] * 5 + [1.0] * 6
    assert figures.legend_place(dip, 1000) == 0.0


def test_a_wide_legend_counts_the_points_under_its_whole_width() -> None:
    """Push: NN rises from 0.1 to 1 over the first 70% of the budget, MC stays at 0.1. A box as
    wide as the panel covers a curve wherever it sits; the lines without a run, one row per
    prefix, keep it narrow enough to sit in the middle, right of the rise."""
    xs = [float(x) for x in range(0, 1001, 50)]
    nn = [min(1.0, 0.1 + 0.9 * max(0.0, x - 200) / 400) for x in xs]
    absent = ["Deep Ensemble", *(f"MC Dropout p={p}" for p in ("0.05", "0.1", "0.3", "0.5"))]
    panel = {
        "lines": [
            {"label": "NN", "legend": "NN (n=3)", "x": xs, "mean": nn},
            {
                "label": "MC Dropout p=0.2",
                "legend": "MC Dropout p=0.2 (n=3)",
                "x": xs,
                "mean": [0.1] * len(xs),
            },
            *({"label": a, "legend": f"{a} (n=0)", "x": [], "mean": []} for a in absent),
        ]
    }
    title = figures.legend_title(panel)
    assert title.split("<br>")[1:] == [
        "no run here (n=0):",
        "Deep Ensemble,",
        "MC Dropout p=0.05, 0.1, 0.3, 0.5",
    ]
    assert figures.legend_place(panel, 1000) == 0.5
    # A low early stretch counts only under a box wide enough to reach it.
    early = [
        {"label": "L", "legend": "L (n=1)", "x": xs, "mean": [0.1 if x < 500 else 1.0 for x in xs]}
    ]
    assert figures.legend_place({"lines": early}, 1000) == 0.0
    wide = [{**early[0], "legend": "L (n=1)" + " " * 60}]
    assert figures.legend_place({"lines": wide}, 1000) == 0.5


def test_a_panel_without_runs_keeps_its_axes() -> None:
    fig4 = _fig("fig4")
    out = figures.curves_figure(fig4)
    slide = next(i for i, p in enumerate(fig4["panels"]) if p["task"] == "slide")
    assert not any(line["x"] for line in fig4["panels"][slide]["lines"])
    axes = {t.xaxis for t in out.data}
    # Reach has an early panel before it, so slide is the 5th subplot (x5) of six.
    assert "x5" in axes and out.layout.xaxis5.title.text == "env steps"


def test_a_panel_without_runs_says_so_rather_than_naming_a_phase() -> None:
    study = load_study("paper")
    result = compute(study, CsvSource(DATA), only=["fig4"], registration=NONE)
    md = markdown(study, result, None)
    assert "- slide (1,000,000 steps, moving average over 50 episodes; drawn: no run yet)" in md
    verdicts = next(ln for ln in md.splitlines() if "paper claims, of which" in ln)
    assert "are true by construction" in verdicts and "{" not in verdicts
    assert "Confirmatory: " in verdicts and "Post hoc (runs before the registration" in verdicts


def test_the_ceiling_is_read_where_every_seed_of_the_line_is() -> None:
    from worker.study.text import _ceiling_md

    line = {"label": "NN", "config_key": "k", "seeds": [5, 6], "x": [1e5, 2e5, 3e5, 4e5],
            "mean": [0.1, 0.5, 0.97, 0.96], "n": [2, 2, 1, 1]}  # fmt: skip
    result = {"figures": [{"panels": [{"task": "push", "steps": 1_000_000, "lines": [line]}]}]}
    assert _ceiling_md(result) == []  # 0.97 is one seed's, the other still training
    line["n"] = [2, 2, 2, 2]
    assert "| push | NN | 2 | 300,000 | 70% |" in _ceiling_md(result)


def test_an_early_panel_needs_every_seed_of_a_line_at_the_ceiling() -> None:
    line = {"label": "NN", "seeds": [5, 6], "x": [1e5, 2e5, 3e5], "mean": [0.2, 0.97, 0.98],
            "n": [2, 1, 1]}  # fmt: skip
    panel = {"steps": 1_000_000, "lines": [line]}
    assert not figures.saturates(panel)
    line["n"] = [2, 2, 2]
    assert figures.saturates(panel)


REGISTERED = DATA.parent / "registered" / "data"


def test_each_long_run_has_a_row_that_its_evaluations_give() -> None:
    """The rows under Fig. 4 against a plain recomputation from the snapshot's CSV: the
    50-episode moving average (5 evaluations) and the raw mean over the last tenth."""
    import csv

    study = load_study("paper")
    result = compute(study, CsvSource(REGISTERED), only=["fig4"])
    (fig,) = result["figures"]
    evals: dict[int, list[tuple[float, float]]] = {}
    with (REGISTERED / "evaluations.csv").open(newline="") as f:
        for e in csv.DictReader(f):
            evals.setdefault(int(e["run_id"]), []).append(
                (float(e["env_steps"]), float(e["test_success"]))
            )
    rows = [(p, r) for p in fig["panels"] if p["task"] == "push" for r in p["runs"]]
    assert [p["runs"] for p in fig["panels"] if p["task"] == "reach"] == [[]]  # a short budget
    assert {r["status"] for _, r in rows} >= {"succeeded"}
    for p, r in rows:
        pts = sorted(evals[r["run_id"]])
        smooth = [
            sum(y for _, y in pts[max(0, i - 4) : i + 1]) / len(pts[max(0, i - 4) : i + 1])
            for i in range(len(pts))
        ]
        for level in ("0.5", "0.9"):
            hits = [x for (x, _), m in zip(pts, smooth, strict=True) if m >= float(level)]
            first = hits[0] if hits else None
            assert r["reached"][level] == first, (r["run_id"], level)
        assert r["unreached"] == ("never" if r["status"] == "succeeded" else "not yet")
        tail = [y for x, y in pts if x > 0.9 * p["steps"]]
        want = sum(tail) / len(tail) if r["status"] == "succeeded" else None
        assert r["last_tenth"] == pytest.approx(want), r["run_id"]
    text = markdown(study, result, None)
    done = next(r for _, r in rows if r["status"] == "succeeded" and r["last_tenth"] >= 0.9)
    assert f"| {done['seed']} | #{done['run_id']} | 1,000,000 |" in text
    assert "| at the ceiling |" in text and done["reading"] == "at the ceiling"


def test_a_long_title_wraps_to_the_figure_width() -> None:
    """A one-panel figure is 800 px wide: a title of 118 characters would run off its edge."""
    fig4 = _fig("fig4")
    push = next(p for p in fig4["panels"] if p["task"] == "push")
    long = "Deviation check: the learner's dropout masks, one sampled network per batch or a " * 2
    out = figures.curves_figure({**fig4, "title": long.strip(), "panels": [push]})
    rows = out.layout.title.text.split("<br>")
    assert len(rows) > 1 and " ".join(rows) == long.strip()
    assert max(len(r) for r in rows) * figures.TITLE_CHAR_PX <= 800 - 120
    short = figures.curves_figure({**fig4, "title": "Push", "panels": [push]})
    assert short.layout.title.text == "Push" and out.layout.margin.t > short.layout.margin.t
