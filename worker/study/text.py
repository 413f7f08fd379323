"""The report's Markdown: the verdict table, one section per figure with its claims, what did
not run, and the extension point for more sections (``Section``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Mapping, Sequence
from datetime import UTC, datetime
from typing import Any

from worker.study.figures import METRIC_NAMES, SATURATED, _steps
from worker.study.model import Cost, Study
from worker.study.results import LONG_BUDGET, RUN_LEVELS, full_points
from worker.study.stats import reaches
from worker.study.tables import _table_md
from worker.study.text_format import fmt as _fmt

#: An extra section: (the figure id it follows, or "" for the end; a function of the study and
#: the result returning Markdown lines). ``worker.study.report.SECTIONS`` lists them.
Section = tuple[str, Callable[[Study, dict[str, Any]], list[str]]]

# --------------------------------------------------------------------------- Markdown


def _ci(p: Mapping[str, Any], lo: str = "low", hi: str = "high") -> str:
    if p.get(lo) is None:
        return f"{_fmt(p['estimate'])} (no interval: n = {'/'.join(map(str, p['n']))})"
    return f"{_fmt(p['estimate'])} [{_fmt(p[lo])}, {_fmt(p[hi])}]"


def _p(v: float | None) -> str:
    if v is None:
        return "–"
    return "< 0.0001" if 0 < v < 1e-4 else f"{v:.2g}" if v < 0.1 else f"{v:.2f}"


def _scale(c: Mapping[str, Any], p: Mapping[str, Any]) -> str:
    """What the estimate is: a difference (select better when > 0), a ratio or a value."""
    if p["baseline"] is None:
        return "value"
    if c["ratio"]:
        return "ratio (geometric mean)"
    if p["measure"].startswith("steps_to"):
        return "steps saved (baseline - select)"
    return "difference (select - baseline)"


def _verdict_cell(phase: Mapping[str, Any]) -> str:
    """A phase's verdict (a claim's own keys, or its ``post_hoc``) with its n or why not."""
    v, n, p_holm, reason = phase["verdict"], phase["n"], phase["p_holm"], phase["reason"]
    waiting = phase.get("waiting") or []
    if v is None:
        return "–"
    extra = [f"n = {n}"] if n else []
    if p_holm is not None and n >= 2:
        extra.append(f"Holm p {_p(p_holm)}")
    if v == "inconclusive" and reason and n < 2 and waiting:
        extra = [f"waiting for {'; '.join(waiting)}"]
    elif v == "inconclusive" and reason and n == 1:
        extra = ["n = 1: one pair, no test"]
    elif v == "inconclusive" and reason and n < 2:
        extra = ["no registered run yet" if "registered seeds" in reason else "no runs yet"]
    return f"**{v}**" + (f" ({', '.join(extra)})" if extra else "")


def _components_md(c: Mapping[str, Any], pairs: list[dict[str, Any]]) -> list[str]:
    lines = [
        "| measure | select | vs | n | analysis | estimate [95% t-interval] | bootstrap 95% "
        "(secondary) | p (t) | p (sign-flip) | margin | unadjusted |",
        "| --- | --- | --- | ---: | --- | --- | --- | ---: | ---: | ---: | --- |",
    ]
    for p in pairs:
        base = p["baseline"] or f"(value {_fmt(c['reference'])})"
        boot = (
            "–" if p.get("boot_low") is None else f"[{_fmt(p['boot_low'])}, {_fmt(p['boot_high'])}]"
        )
        if c["expect"] == "differ" and p.get("p_two_sided"):
            pt, pp = p["p_two_sided"]
            p_cells = f"{_p(pt)} (2-sided) | {_p(pp)} (2-sided)"
        else:
            p_cells = f"{_p(p['p_t'])} | {_p(p['p_perm'])}"
        lines.append(
            f"| {p['measure']} | {p['select']} | {base} | {'/'.join(map(str, p['n']))} "
            f"| {p['analysis']}, {_scale(c, p)} | {_ci(p)} | {boot} | {p_cells} "
            f"| {_fmt(p.get('margin'))} | {p['verdict']} |"
        )
    return [*lines, ""]


def _claims_md(result: dict[str, Any], figure_id: str) -> list[str]:
    lines = []
    for c in result["claims"]:
        if c["figure"] != figure_id or c["family"] == "exploratory":
            continue
        family = "paper claim (Holm family)" if c["family"] == "paper" else "check (unadjusted)"
        metric = f" of {METRIC_NAMES.get(c['metric'], c['metric'])}" if c["metric"] else ""
        lines += [
            f"**Claim `{c['id']}`** ({family}): {c['text']}  ",
            f"Measures: {', '.join(f'`{m}`' for m in c['measures'])}{metric}"
            + (f", from `{c['bench']}`" if c.get("bench") else "")
            + f". Rule (registered): {c['rule']}.  ",
        ]
        if c.get("by_construction"):
            lines.append(f"True by construction: {c['by_construction']}.  ")
        seeds = "benchmark reps" if c.get("bench") else "seeds " + ", ".join(map(str, c["seeds"]))
        lines += [
            f"**Confirmatory verdict ({seeds}, runs after the registration): "
            f"{c['verdict']}**" + (f" ({c['reason']})" if c["reason"] else ""),
            "",
        ]
        if any(min(p["n"]) > 0 for p in c["pairs"]):
            lines += _components_md(c, c["pairs"])
        if c.get("code_versions"):
            listed = ", ".join(f"`{v}` ({n})" for v, n in c["code_versions"].items())
            one = "one learning code" if len(c["code_versions"]) == 1 else "**several versions**"
            lines += [f"Code of its confirmatory runs: {listed}: {one}.", ""]
        post = c["post_hoc"]
        if any(min(p["n"]) > 0 for p in c["post_hoc_pairs"]):
            lines += [
                f"Post hoc (runs before the registration, or of other seeds; the same rules, "
                f"their own Holm family): **{post['verdict']}**"
                + (f" ({post['reason']})" if post.get("reason") else ""),
                "",
                *_components_md(c, c["post_hoc_pairs"]),
            ]
    return lines


def _registration_md(result: dict[str, Any]) -> list[str]:
    reg = result.get("registration")
    if not reg:
        return [
            "No registration: the study registers no rules, so its verdicts use every "
            "finished run and none of them is confirmatory in the registered sense.",
            "",
        ]
    runs = reg["runs"]
    if reg.get("commit"):
        head = (
            f"Registration `{reg['id']}` ({reg['date']}): commit `{reg['commit']}` at "
            f"{reg['committed_at']} (the oldest commit of the study file that adds its id)."
        )
    else:
        head = f"Registration `{reg['id']}`: **not found** ({reg.get('error')})."
    versions = ", ".join(f"`{v}` ({n})" for v, n in runs.get("versions", {}).items())
    one = (
        " one code version trained them all."
        if len(runs.get("versions", {})) == 1
        else " **more than one code version trained them**: the confirmatory runs of a claim "
        "should share one (each claim below lists its runs' versions; `git diff` between them "
        "shows whether worker/core changed)."
    )
    check = (
        f"Run check: {runs['after']} finished runs started after that commit (the first at "
        f"{runs['first_after']}) and count as confirmatory where their seed is registered; "
        f"{runs['before']} started before it (a continued run counts from the start of the run "
        "it continues) and are shown only as post hoc numbers. Code of "
        f"the runs after it: {versions};{one}"
        if runs["after"]
        else f"Run check: none of the {runs['before']} finished runs started after that "
        "commit, so every number below is post hoc (old-rule runs under the new rules); the "
        "confirmatory verdicts wait for the registered runs."
    )
    superseded = runs.get("superseded") or []
    if superseded:
        check += (
            f" {len(superseded)} finished run(s) share a config and seed with a later finished "
            f"run and are not used (the later one is, whatever either result): "
            f"{', '.join(map(str, superseded))}."
        )
    return [
        "## Registration",
        "",
        head,
        "",
        check,
        "",
        "<details><summary>The registered rules</summary>",
        "",
        reg["rules"].strip(),
        "",
        "</details>",
        "",
    ]


def _verdicts_md(result: dict[str, Any]) -> list[str]:
    paper = [c for c in result["claims"] if c["family"] == "paper"]

    def count(key: Callable[[Mapping[str, Any]], str | None], built: bool) -> str:
        got: dict[str, int] = {}
        for c in paper:
            if bool(c.get("by_construction")) == built:
                v = key(c) or "–"
                got[v] = got.get(v, 0) + 1
        return ", ".join(f"{n} {v}" for v, n in sorted(got.items())) or "none"

    lines = [
        "## Verdicts",
        "",
        f"The {len(paper)} paper claims, of which "
        f"{sum(bool(c.get('by_construction')) for c in paper)} are true by construction (their "
        "data can only agree) and are counted apart. Confirmatory: "
        f"{count(lambda c: c['verdict'], False)} (by "
        f"construction: {count(lambda c: c['verdict'], True)}). Post hoc (runs before the "
        f"registration, or of other seeds): {count(lambda c: c['post_hoc']['verdict'], False)} "
        f"(by construction: {count(lambda c: c['post_hoc']['verdict'], True)}). Checks and "
        "exploratory comparisons are not counted here.",
        "",
        "| claim | family | confirmatory | post hoc | estimates (confirmatory, else post hoc) |",
        "| --- | --- | --- | --- | --- |",
    ]
    for c in result["claims"]:
        if c["family"] == "exploratory":
            continue
        pairs = c["pairs"] if any(min(p["n"]) > 0 for p in c["pairs"]) else c["post_hoc_pairs"]
        which = "" if pairs is c["pairs"] else "post hoc: "
        est = "; ".join(
            f"{p['measure']} {p['select']}"
            + (f" vs {p['baseline']}" if p["baseline"] else "")
            + f": {_ci(p)}"
            for p in pairs
            if min(p["n"]) > 0
        )
        fam = c["family"] + (" (true by construction)" if c.get("by_construction") else "")
        lines.append(
            f"| `{c['id']}` | {fam} "
            f"| {_verdict_cell(c)} | {_verdict_cell(c['post_hoc'])} "
            f"| {which}{est or '–'} |"
        )
    return [*lines, ""]


def _phase_pairs(c: Mapping[str, Any]) -> list[tuple[str, dict[str, Any]]]:
    """(phase, component) of a claim, confirmatory first, components with data only."""
    return [
        (phase, p)
        for phase, pairs in (("confirmatory", c["pairs"]), ("post hoc", c["post_hoc_pairs"]))
        for p in pairs
        if min(p["n"]) > 0
    ]


def _long_runs_md(fig: Mapping[str, Any]) -> list[str]:
    """Each run of a figure's long-budget panels: what one run of hours did."""
    rows = []
    for p in fig.get("panels", []):
        for r in p.get("runs", []):
            reached = " | ".join(
                _steps(v) if v is not None else r["unreached"] for v in r["reached"].values()
            )
            rows.append(
                f"| {p['task']} | {r['line']} | {r['seed']} | #{r['run_id']} "
                f"| {_steps(r['steps'])} | {reached} | {_fmt(r['last_tenth'])} | {r['reading']} |"
            )
    if not rows:
        return []
    metric = METRIC_NAMES.get(fig.get("metric") or "test_success", "success")
    levels = [str(v) for v in RUN_LEVELS]
    return [
        f"**Each run** of the panels at {_steps(LONG_BUDGET)} steps or more: the step at which "
        f"its curve as drawn first reaches {' and '.join(levels)} {metric}, and, once it has "
        f"finished, its mean {metric} over the last tenth of the budget (reading: at the "
        f"ceiling from {levels[1]}, learns from {levels[0]}, else not learnt).",
        "",
        f"| task | line | seed | run | steps so far | to {' | to '.join(levels)} | last tenth "
        "| reading |",
        "| --- | --- | ---: | --- | ---: | " + "---: | " * len(levels) + "---: | --- |",
        *rows,
        "",
    ]


def _ceiling_md(result: dict[str, Any]) -> list[str]:
    """Where curves saturate: the step at which a line's mean first reaches 0.95."""
    rows = []
    seen = set()
    for fig in result["figures"]:
        for p in fig.get("panels", []):
            for ln in p["lines"]:
                key = (p["task"], ln["config_key"])
                if key in seen or not ln["x"]:
                    continue
                seen.add(key)
                hit = next(
                    (x for x, m in full_points(ln) if m is not None and reaches(m, SATURATED)), None
                )
                if hit is None:
                    continue
                share = 1 - hit / p["steps"]
                rows.append(
                    f"| {p['task']} | {ln['label']} | {len(ln['seeds'])} | {_steps(hit)} "
                    f"| {share:.0%} |"
                )
    if not rows:
        return []
    return [
        "**Ceiling.** The step at which a line's mean success first reaches 0.95 and the share "
        "of the budget it then spends at the ceiling, where a whole-budget AUC measures the "
        "ceiling rather than learning speed (hence the registered early measures):",
        "",
        "| task | line | seeds | mean >= 0.95 from | budget after it |",
        "| --- | --- | ---: | ---: | ---: |",
        *rows,
        "",
    ]


def _signs_md(result: dict[str, Any]) -> list[str]:
    """How many MC-vs-NN point estimates of the paper's claims favour each side."""
    favour = {"MC Dropout": 0, "NN": 0, "neither": 0}
    phases: set[str] = set()
    for c in result["claims"]:
        if c["family"] != "paper":
            continue
        for phase, p in _phase_pairs(c):
            if p["baseline"] != "NN" or not p["select"].startswith("MC Dropout"):
                continue
            phases.add(phase)
            est = p["estimate"]
            sign = est - 1 if c["ratio"] else est
            if c["expect"] == "not_above" or c["expect"] == "above":
                favour["MC Dropout" if sign > 0 else "NN" if sign < 0 else "neither"] += 1
    total = sum(favour.values())
    if not total:
        return []
    return [
        f"**Direction.** Of the {total} MC Dropout-against-NN point estimates of the paper's "
        f"claims ({' and '.join(sorted(phases))} runs; every measure and pair), "
        f"{favour['NN']} favour NN, {favour['MC Dropout']} favour MC Dropout and "
        f"{favour['neither']} neither. No single one of them is decisive (the table of each "
        "claim gives its interval); together they lean against the paper's reading.",
        "",
    ]


def _exploratory_md(result: dict[str, Any]) -> list[str]:
    lines = [
        "## Exploratory findings",
        "",
        "Not registered: found in the data after the runs, two-sided and unadjusted, so they "
        "suggest what to test next and decide nothing. Each row is a paired comparison (or "
        "one sample against a value) with the paired t-interval and both tests' two-sided p.",
        "",
        *_ceiling_md(result),
        *_signs_md(result),
        "| finding | runs | measure | n | estimate [95% t-interval] | p (t, 2-sided) | "
        "p (sign-flip, 2-sided) | reading |",
        "| --- | --- | --- | ---: | --- | ---: | ---: | --- |",
    ]
    for c in result["claims"]:
        if c["family"] != "exploratory":
            continue
        pairs = _phase_pairs(c)
        if not pairs:
            lines.append(f"| {c['text']} | – | {c['statistic']} | 0 | not run yet | – | – | – |")
            continue
        for phase, p in pairs:
            two = p.get("p_two_sided") or (None, None)
            vs = f" vs {p['baseline']}" if p["baseline"] else f" vs {_fmt(c['reference'])}"
            lines.append(
                f"| {c['text']} (`{c['id']}`) | {phase}: {p['select']}{vs} | {p['measure']} "
                f"| {'/'.join(map(str, p['n']))} | {_ci(p)} | {_p(two[0])} | {_p(two[1])} "
                f"| {p['verdict']} |"
            )
    return [*lines, ""]


def _deviations_md(study: Study, result: dict[str, Any]) -> list[str]:
    claims = {c["id"]: c for c in result["claims"]}
    lines = [
        "## Deviations from the paper",
        "",
        "Where this reproduction departs from the paper, why, and (where one was registered) "
        "the check that shows whether it matters; a check is unadjusted and two-sided.",
        "",
    ]
    for d in study.deviations:
        lines += [
            f"- **{d.id}.** Paper: {d.paper} Ours: {d.ours} Why: {d.why}",
        ]
        c = claims.get(d.check or "")
        if c is None:
            continue
        pairs = _phase_pairs(c)
        if not pairs:
            lines.append(f"  Check `{c['id']}`: not run yet (registered seeds {_seeds(c)}).")
            continue
        verdict = c["verdict"] if c["pairs"] and min(c["pairs"][0]["n"]) > 1 else None
        shown = "; ".join(
            f"{phase} {p['measure']} {p['select']} vs {p['baseline']}: {_ci(p)}, {p['verdict']}"
            for phase, p in pairs
        )
        lines.append(
            f"  Check `{c['id']}`"
            + (f" (confirmatory: **{verdict}**)" if verdict else "")
            + f": {shown}."
        )
    return [*lines, ""]


def _seeds(c: Mapping[str, Any]) -> str:
    return ", ".join(map(str, c["seeds"]))


def _missing_split(study: Study, prog: Mapping[str, Any]) -> str:
    """How many runs not submitted are of the registration's seeds, and how many are not."""
    reg = study.registration
    if reg is None:
        return f"{prog['missing']} runs"
    other = prog["missing"] - prog["missing_registered"]
    seeds = ", ".join(map(str, reg.seeds))
    return (
        f"{prog['missing_registered']} of the registered seeds ({seeds}) and {other} of the "
        "other seeds, which would only give post hoc numbers"
    )


def _pricing_md(cost: Cost) -> str:
    factors = ", ".join(f"{k} {v:g}x" for k, v in cost.critic_factor.items())
    return (
        f"Priced from a measured run: {cost.task} / {cost.critic}, {_steps(cost.steps)} "
        f"steps in {cost.seconds:,.0f} s using {cost.cores} cores; other critics scale by "
        f"their measured wall-time ratio ({factors}), budgets linearly in steps (the Reach "
        "family the same way; on a quiet machine a Reach NN run of 10,000 steps took 43 s, "
        "docs/benchmarks_train.md, about the same cost per step)."
    )


def _not_run_md(study: Study, result: dict[str, Any]) -> list[str]:
    prog = result["progress"]
    cost = study.cost
    lines = ["## Registered runs still to run, and what they cost", ""]
    if cost is not None:
        lines += [_pricing_md(cost), ""]
    if prog["unfinished"]:
        priced = prog.get("unfinished_cpu_hours") is not None
        lines += [
            "Submitted but not finished when the report was written (their figures use the "
            "seeds that did finish; statistics only finished runs); steps left are the budget "
            "less the steps the runs recorded:",
            "",
            "| task | line | status | seeds | steps left |" + (" CPU-hours |" if priced else ""),
            "| --- | --- | --- | --- | ---: |" + (" ---: |" if priced else ""),
            *(
                f"| {u['task']} | {u['line']} | {u['status']} | {', '.join(map(str, u['seeds']))} "
                f"| {_steps(u['steps_left'])} |"
                + (f" {u['cpu_hours_left']:.1f} |" if priced else "")
                for u in prog["unfinished"]
            ),
            "",
        ]
        if priced:
            lines += [
                "Left to train of the submitted runs: "
                f"{prog['unfinished_cpu_hours']:.1f} CPU-hours.",
                "",
            ]
    if not prog["missing"]:
        return [*lines, "Every run the study file wants was submitted.", ""]
    lines += [
        f"{prog['missing']} runs the study file wants have not been submitted yet "
        f"({_missing_split(study, prog)}):",
        "",
        "| task | line | steps | seeds |",
        "| --- | --- | ---: | --- |",
        *(
            f"| {m['task']} | {m['line']} | {_steps(m['steps'])} | "
            f"{', '.join(map(str, m['seeds']))} |"
            for m in prog.get("missing_lines", [])
        ),
        "",
    ]
    if cost is not None:
        lines += [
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
        f"`ugarl study run {study.name} --api URL` submits exactly these runs (`--only` "
        "figures, `--where key=value,...` configs and `--seeds` narrow it, e.g. `--only fig4 "
        "--where task=push,critic=nn --seeds 5:8` for Push's first three NN seeds); "
        "`ugarl study report` then decides the claims with the registered rules. Runs that "
        "start before the registering commit can never count as confirmatory.",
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


def markdown(
    study: Study,
    result: dict[str, Any],
    api: str | None,
    extra: str = "",
    sections: Sequence[Section] = (),
) -> str:
    """report.md's text; each of ``sections`` follows its figure's section (or the end)."""
    prog = result["progress"]
    now = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    load = ", ".join(f"{v:.1f}" for v in os.getloadavg())
    machine = (
        f"Machine at report time: {os.cpu_count()} cores, load average (1, 5, 15 min) {load}; "
        "the runs shared it with the session's other work, so the study runs' wall times "
        "(Table I) are upper bounds and their ratios noisier than a benchmark's; the "
        "ensemble-cost claim reads an interleaved benchmark instead (`bench/study_cost.py`)."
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
        f"{prog['counts']['failed']} failed, {prog['missing']} wanted by the study file but not "
        f"submitted: {_missing_split(study, prog)}). "
        f"Seeds: {', '.join(map(str, result['seeds']))}. Statistics use finished runs only; "
        "curves also draw runs still training, point by point over the seeds that reached "
        "that point.",
        "",
        "Analysis (registered, below): per claim the configs are paired by seed (the same seed "
        "gives both the same initial weights and evaluation goals); primary numbers are the "
        "paired t-interval and the exact sign-flip permutation test (all 2^n sign patterns), "
        "Holm-adjusted across the 12 paper claims; the percentile bootstrap is a secondary "
        "column. Coverage of the 95% intervals at n = 5, simulated "
        "(tests/worker/study/test_stats.py): t-interval 95% for normal differences, 92% for "
        "gamma(2)-skewed ones (88% for exponential ones); the percentile bootstrap 84% for "
        "normal ones, which is why it is no longer primary.",
        "",
        _versions_md(prog["code_versions"]),
        "",
        machine,
        "",
        *_registration_md(result),
        *_verdicts_md(result),
    ]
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
                    f"{ln['label']} {ln['finished']}/{len(ln['wanted'])}"
                    + (f" (drawn: {', '.join(map(str, ln['seeds']))})" if ln["seeds"] else "")
                    for ln in p["lines"]
                )
                drawn = (
                    "no run yet"
                    if not any(ln["seeds"] for ln in p["lines"])
                    else "registered runs after the registration"
                    if p.get("phase") == "confirmatory"
                    else "runs from before the registration (post hoc)"
                )
                lines.append(
                    f"- {p['task']} ({_steps(p['steps'])} steps"
                    + (f", moving average over {p['smooth']} episodes" if p["smooth"] else "")
                    + f"; drawn: {drawn}): finished / wanted seeds per line: {per}."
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
        lines += _long_runs_md(fig)
        if fig["kind"] == "table":
            lines += [*_table_md(fig), ""]
        lines += _claims_md(result, fig["id"])
        for after, section in sections:
            if after == fig["id"]:
                lines += section(study, result)
    if result.get("reference_png"):
        lines += [
            "## Push against a reference DDPG+HER",
            "",
            "Our NN baseline against TianhongDai/hindsight-experience-replay at the same "
            "hyper-parameters, seed 0 and one worker each, both read the same way (the "
            "reference's per-epoch evaluation, 10 test episodes every 5,000 steps; ours at the "
            "same steps) and smoothed alike; the dotted lines mark where each run ends. Method "
            "and numbers: [reference/README.md](reference/README.md).",
            "",
            f"![Push against the reference]({result['reference_png']})",
            "",
        ]
    lines += _exploratory_md(result)
    lines += _deviations_md(study, result)
    lines += _not_run_md(study, result)
    for after, section in sections:
        if not after:
            lines += section(study, result)
    if extra:
        lines += [extra.rstrip(), ""]
    lines += [
        "## Files",
        "",
        "- `curves.csv`: every curve drawn (mean and 95% t-band per evaluation point).",
        "- `claims.csv`: every claim's per-seed values, estimate, interval and verdict.",
        "- `heatmaps.csv`: the heatmap cells drawn (run, episode, chosen goal, percentile).",
        "- `data/`: the runs, evaluations and grids the report read, and each run's last "
        "episode (input of `--from`, and of `ugarl db restore`, which loads it into an empty "
        "database on a machine that lost the study's).",
        "",
    ]
    return "\n".join(lines)
