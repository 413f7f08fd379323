"""The study's tables: the CSV files next to the report, and Table I's Markdown (the study's
own wall times and the ``ugarl bench`` measurements, read from the JSON the benches write
beside docs/benchmarks_train.md and docs/benchmarks_critics.md; the benches render their
Markdown tables with the same functions, so doc and report show the same numbers).
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

from worker.study.text_format import fmt

# --------------------------------------------------------------------------- CSVs


def write_csvs(result: dict[str, Any], out: Path) -> list[Path]:
    """curves.csv (mean and 95% t-band per point), claims.csv (per claim, phase, measure and
    pair: per-seed values, t-interval as ci_low/ci_high, bootstrap, both tests' p, verdicts)."""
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
                "family",
                "phase",
                "measure",
                "select",
                "baseline",
                "task",
                "steps",
                "analysis",
                "n",
                "estimate",
                "ci_low",
                "ci_high",
                "bootstrap_low",
                "bootstrap_high",
                "p_t",
                "p_sign_flip",
                "margin",
                "values_by_seed",
                "baseline_values_by_seed",
                "pair_verdict",
                "claim_p_holm",
                "claim_verdict",
            ]
        )
        for c in result["claims"]:
            for phase, pairs, summary in (
                ("confirmatory", c["pairs"], c),
                ("post_hoc", c["post_hoc_pairs"], c["post_hoc"]),
            ):
                for p in pairs:
                    if phase == "post_hoc" and min(p["n"]) == 0:
                        continue  # every claim keeps its confirmatory rows, even empty ones
                    w.writerow(
                        [
                            c["id"],
                            c["figure"],
                            c["family"],
                            phase,
                            p["measure"],
                            p["select"],
                            p["baseline"] or "",
                            _blank(p["task"]),
                            _blank(p["steps"]),
                            p["analysis"],
                            "/".join(str(n) for n in p["n"]),
                            _blank(p["estimate"]),
                            _blank(p["low"]),
                            _blank(p["high"]),
                            _blank(p["boot_low"]),
                            _blank(p["boot_high"]),
                            _blank(p["p_t"]),
                            _blank(p["p_perm"]),
                            _blank(p["margin"]),
                            " ".join(f"{k}:{v:.6g}" for k, v in p["values"].items()),
                            " ".join(f"{k}:{v:.6g}" for k, v in p["baseline_values"].items()),
                            p["verdict"],
                            _blank(summary.get("p_holm")),
                            summary["verdict"],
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


DOCS = Path(__file__).resolve().parents[2] / "docs"
#: What ``bench/bench_train.py`` measured (whole-run wall times), written beside its Markdown.
TRAIN_BENCH = DOCS / "benchmarks_train.json"
#: What ``bench/bench_critics.py`` measured (per-call costs), written beside its Markdown.
CRITICS_BENCH = DOCS / "benchmarks_critics.json"
#: Rows of the critic benchmark (one torch thread, wall clock) quoted in Table I.
BENCH_ROWS = ("train", "update", "score", "score_shared")


def wall_table(data: dict[str, Any]) -> str:
    """bench_train's wall-time table: medians, the runs, ratios to nn (same precision and the
    reference precision)."""
    ref = data["reference_precision"]
    med = {(r["critic"], r["learner_precision"]): r["median_s"] for r in data["wall"]}
    rows = [
        f"| critic | learner_precision | median wall (s) | runs (s) | ratio to nn (same "
        f"precision) | ratio to nn {ref} |",
        "| --- | --- | ---: | --- | ---: | ---: |",
    ]
    for r in data["wall"]:
        m, precision = r["median_s"], r["learner_precision"]
        runs = ", ".join(f"{t:.1f}" for t in r["runs_s"])
        rows.append(
            f"| {r['critic']} | {precision} | {m:.1f} | {runs} | {m / med['nn', precision]:.2f}x "
            f"| {m / med['nn', ref]:.2f}x |"
        )
    return "\n".join(rows)


def critics_table(
    cells: dict[str, dict[str, float]], data: dict[str, Any], rows: tuple[str, ...] | None = None
) -> str:
    """bench_critics' table of milliseconds per call, ``cells[row][critic]``, with each cell's
    ratio to NN's cell of the row (or of the row named in ``data["base"]``)."""
    critics, labels, base = data["critics"], data["labels"], data["base"]
    lines = [
        "| | " + " | ".join(labels[c] for c in critics) + " |",
        "| --- |" + " ---: |" * len(critics),
    ]
    for row, label in data["rows"].items():
        if rows is not None and row not in rows:
            continue
        nn = cells[base.get(row, row)]["nn"]
        out = []
        for c in critics:
            t = cells[row].get(c)
            out.append("–" if t is None else f"{t:.2f} ms ({t / nn:.1f}x)")
        lines.append(f"| {label} | " + " | ".join(out) + " |")
    return "\n".join(lines)


def _bench(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text(encoding="utf-8")) if path.is_file() else None


def bench_md(train: Path = TRAIN_BENCH, critics: Path = CRITICS_BENCH) -> list[str]:
    """Table I's measurements from ``ugarl bench`` (the benches' JSON beside
    docs/benchmarks_train.md and docs/benchmarks_critics.md)."""
    lines: list[str] = []
    data = _bench(train)
    if data and data.get("wall"):
        lines += [f"From `{_rel(train)}` (command `{data['command']}`):", ""]
        lines += [*wall_table(data).splitlines(), ""]
    data = _bench(critics)
    one = data["threads"].get("1") if data else None
    if data and one:
        lines += [f"From `{_rel(critics)}` (command `{data['command']}`, one torch thread, "
                  "wall clock):", ""]  # fmt: skip
        lines += [*critics_table(one["wall_ms"], data, BENCH_ROWS).splitlines(), ""]
    if not lines:
        return [f"({_rel(train)} and {_rel(critics)} hold no measurements here.)"]
    return lines


def _rel(path: Path) -> str:
    try:
        return path.relative_to(DOCS.parent).as_posix()
    except ValueError:
        return str(path)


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
        paper, ratio = fmt(r["paper_minutes"], 3), times(r["paper_ratio"])
        if r["critic"] == "ensemble" and r["paper_minutes"] is not None:
            paper, ratio = "> " + paper, "> " + ratio  # the paper gives a lower bound
        lines.append(
            f"| {r['label']} | {len(r['seconds'])} | {fmt(r['median_seconds'], 3)} "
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
