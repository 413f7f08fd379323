"""The registered analysis of a study's claims (``studies/<name>.toml [registration]``).

Per claim, measure and (select, baseline) pair, the per-seed values of both configs are paired
by seed; the difference per seed (baseline - select for statistics where lower is better, the
log ratio for ratio claims, the value itself against a fixed value) is tested with a paired
t-interval / t-test and the exact sign-flip permutation test (``worker.study.stats``), the
bootstrap kept as a secondary interval. Runs split in two phases: *confirmatory* (a seed of the
claim's registered seeds whose runs started after the registering commit) and *post hoc*
(every other finished run); each phase gets its own verdicts under the same rules.

A component counts only with its sign-flip p at most alpha (unadjusted). A claim of family
``paper`` holds when its t-test p is at most alpha after Holm's adjustment across the family;
its p: within a pair the measures are alternatives (the smallest p times their number), across
pairs every pair must hold (the largest; an intersection-union test), not_above claims need
every component (the largest). It is contradicted when its opposite p (the smallest over the
components whose sign-flip p in that direction is at most alpha, times their number) is at
most alpha after Holm; a contradiction wins. A claim without data counts with p = 1, so the
family's size is the registered one. Family ``check`` claims are two-sided and unadjusted.
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from worker.study import stats
from worker.study.model import (
    GRID_STATISTICS,
    LOWER_IS_BETTER,
    STUDIES_DIR,
    SUCCESS_STATISTICS,
    Claim,
    Figure,
    Filter,
    Measure,
)
from worker.study.runs import StudyRuns, label
from worker.study.select import claim_task, resolve

PHASES = ("confirmatory", "post_hoc")
#: The sign-flip test reaches p <= 0.05 from this many pairs on (2^-5 = 0.031).
MIN_DECIDING_N = 5

Values = dict[int, tuple[float, bool]]  # seed (or rep) -> (value, confirmatory run)


def _bench_values(runs: StudyRuns, claim: Claim, flt: Filter) -> tuple[Values, str | None]:
    """wall_time per rep of ``flt``'s critic from the claim's benchmark CSV."""
    assert claim.bench is not None
    path = STUDIES_DIR.parent / claim.bench
    if not path.is_file():
        return {}, f"benchmark not run yet ({claim.bench})"
    out: Values = {}
    with path.open(newline="", encoding="utf-8") as f:
        for row in csv.DictReader(f):
            if row.get("critic") != flt.get("critic"):
                continue
            rep = int(row["rep"])
            started = row.get("started_at") or None
            out[rep] = (float(row["seconds"]), runs.confirmatory({"started_at": started}))
    return out, None


def _run_values(
    runs: StudyRuns, fig: Figure, claim: Claim, measure: Measure, flt: Filter, metric: str | None
) -> Values:
    cfg = resolve(fig, flt, claim_task(fig))
    out: Values = {}
    for seed, run in sorted(runs.of(cfg).items()):
        v = runs.statistic(run, claim, measure, metric)
        if v is not None and math.isfinite(v):
            out[seed] = (v, runs.confirmatory(run))
    return out


def _phase_of(confirmatory: bool, seed: int, claim_seeds: set[int], bench: bool) -> str:
    ok = confirmatory and (bench or seed in claim_seeds)
    return "confirmatory" if ok else "post_hoc"


def _margin(claim: Claim, measure: Measure, base: list[float]) -> float:
    """not_above's margin: fixed, or a share of the baseline's headroom."""
    if claim.margin_of_headroom is None or not base:
        return claim.margin
    mean = float(np.mean(base))
    if measure.statistic in SUCCESS_STATISTICS:
        return claim.margin_of_headroom * max(0.0, 1.0 - mean)
    return claim.margin_of_headroom * mean


def _component(
    claim: Claim,
    measure: Measure,
    sel: dict[int, float],
    base: dict[int, float] | None,
    alpha: float,
) -> dict[str, Any]:
    """One measure and pair in one phase: the registered numbers and an unadjusted verdict."""
    lower_better = measure.statistic in LOWER_IS_BETTER
    log = claim.ratio and base is not None
    out: dict[str, Any] = {"margin": None, "scale": "ratio" if claim.ratio else "difference"}
    if base is None:
        d = [sel[k] for k in sorted(sel)]
        analysis, n = "one-sample", [len(d)]
        hold_ref, contra_ref = claim.reference, claim.lower_reference
    else:
        common = sorted(set(sel) & set(base))
        hold_ref, contra_ref = claim.reference, claim.lower_reference
        if log:
            hold_ref, contra_ref = math.log(hold_ref), math.log(contra_ref)
        if claim.expect == "not_above":
            margin = _margin(claim, measure, [base[k] for k in common] or list(base.values()))
            out["margin"] = margin
            hold_ref = hold_ref + margin
        if len(common) >= 2 or min(len(sel), len(base)) < 2:
            analysis, n = "paired", [len(common)]
            if log:
                d = [math.log(sel[k] / base[k]) for k in common]
            elif lower_better:
                d = [base[k] - sel[k] for k in common]
            else:
                d = [sel[k] - base[k] for k in common]
        else:
            analysis, n, d = "unpaired", [len(sel), len(base)], []
    hold_above = claim.expect != "not_above"
    if analysis == "unpaired":
        assert base is not None
        a, b = list(sel.values()), list(base.values())
        if log:
            a, b = [math.log(v) for v in a], [math.log(v) for v in b]
        if lower_better:
            a, b = b, a
        t = stats.unpaired_test(a, b, hold_ref, contra_ref, hold_above)
    else:
        t = stats.mean_test(d, hold_ref, contra_ref, hold_above)
    conv = math.exp if log else float
    out.update(
        {
            "analysis": analysis,
            "n": n,
            "differences": d,
            "estimate": None if t.n == 0 else conv(t.estimate),
            "low": None if t.low is None else conv(t.low),
            "high": None if t.high is None else conv(t.high),
            "boot_low": None if t.boot_low is None else conv(t.boot_low),
            "boot_high": None if t.boot_high is None else conv(t.boot_high),
            "p_t": t.p_t_hold,
            "p_perm": t.p_perm_hold,
            "p_t_contra": t.p_t_contra,
            "p_perm_contra": t.p_perm_contra,
        }
    )
    if claim.expect == "differ":
        two = _two_sided(out)
        out["p_two_sided"] = two
        # The sign-flip p in the estimate's direction: its two-sided floor at n = 5 is 1/16.
        toward = None if t.p_perm_hold is None else min(t.p_perm_hold, t.p_perm_contra or 1.0)
        out["verdict"] = (
            "inconclusive"
            if two is None or toward is None
            else "differs"
            if two[0] <= alpha and toward <= alpha
            else "no difference detected"
        )
    elif t.p_t_hold is None:
        out["verdict"] = "inconclusive"
    elif max(t.p_t_hold, t.p_perm_hold or 1.0) <= alpha:
        out["verdict"] = "holds"
    elif max(t.p_t_contra or 1.0, t.p_perm_contra or 1.0) <= alpha:
        out["verdict"] = "contradicted"
    else:
        out["verdict"] = "inconclusive"
    return out


def _two_sided(c: Mapping[str, Any]) -> tuple[float, float] | None:
    if c["p_t"] is None:
        return None
    return (
        min(1.0, 2 * min(c["p_t"], c["p_t_contra"])),
        min(1.0, 2 * min(c["p_perm"], c["p_perm_contra"])),
    )


def _claim_components(
    runs: StudyRuns, fig: Figure, claim: Claim, alpha: float
) -> tuple[dict[str, list[dict[str, Any]]], str | None]:
    metric = _metric(claim, fig)
    claim_seeds = set(runs.study.claim_seeds(claim))
    bench = claim.bench is not None
    note = None
    phases: dict[str, list[dict[str, Any]]] = {p: [] for p in PHASES}
    for measure in claim.measure_list():
        for sel in claim.select:
            if bench:
                svals, note = _bench_values(runs, claim, sel)
            else:
                svals = _run_values(runs, fig, claim, measure, sel, metric)
            bases: list[dict[str, Any] | None] = [*claim.baseline] if claim.baseline else [None]
            for base_flt in bases:
                if base_flt is None:
                    bvals: Values | None = None
                elif bench:
                    bvals, note = _bench_values(runs, claim, base_flt)
                else:
                    bvals = _run_values(runs, fig, claim, measure, base_flt, metric)
                for phase in PHASES:

                    def keep(vals: Values, phase: str = phase) -> dict[int, float]:
                        return {
                            k: v
                            for k, (v, conf) in vals.items()
                            if _phase_of(conf, k, claim_seeds, bench) == phase
                        }

                    s_p = keep(svals)
                    b_p = None if bvals is None else keep(bvals)
                    comp = _component(claim, measure, s_p, b_p, alpha)
                    scfg = None if bench else resolve(fig, sel, claim_task(fig))
                    phases[phase].append(
                        {
                            "measure": measure.name,
                            "select": label(sel),
                            "baseline": None if base_flt is None else label(base_flt),
                            "task": None if scfg is None else scfg["task"],
                            "steps": None if scfg is None else scfg["steps"],
                            "values": {str(k): v for k, v in sorted(s_p.items())},
                            "baseline_values": {str(k): v for k, v in sorted((b_p or {}).items())},
                            **comp,
                        }
                    )
    return phases, note


def _summary(claim: Claim, comps: list[dict[str, Any]], alpha: float) -> dict[str, Any]:
    """A claim's phase before Holm: its holds-side and contradiction-side p-values.

    A component counts for the claim only with its sign-flip p <= alpha; then, within a pair
    the measures are alternatives (the smallest t-test p times their number), across pairs
    every one must hold (the largest); not_above needs every component (the largest)."""
    tested = [c for c in comps if c["p_t"] is not None]
    if claim.expect == "differ":
        diffs = [c for c in tested if c["verdict"] == "differs"]
        verdict = (
            "inconclusive"
            if not tested
            else "differs"
            if diffs
            else "no difference detected"
            if len(tested) == len(comps)
            else "inconclusive"
        )
        p = min((c["p_two_sided"][0] for c in tested), default=None)
        return {"verdict": verdict, "p_t": p, "p_perm": None, "p_contra": None, "n": _n(comps)}

    def gated(c: Mapping[str, Any]) -> float:
        ok = c["p_t"] is not None and c["p_perm"] <= alpha
        return c["p_t"] if ok else 1.0

    if claim.expect == "not_above":
        p_t = max((gated(c) for c in comps), default=1.0)
        decisive = comps
    else:
        pairs: dict[tuple[str, str | None], list[dict[str, Any]]] = {}
        for c in comps:
            pairs.setdefault((c["select"], c["baseline"]), []).append(c)
        per_pair, decisive = [], []
        for group in pairs.values():
            best = min(group, key=gated)
            per_pair.append(min(1.0, len(group) * gated(best)))
            decisive.append(best)
        p_t = max(per_pair, default=1.0)
    perms = [c["p_perm"] for c in decisive if c["p_perm"] is not None]
    k = len(comps)
    contra = [min(1.0, k * c["p_t_contra"]) for c in tested if c["p_perm_contra"] <= alpha]
    return {
        "verdict": None,
        "p_t": p_t,
        "p_perm": max(perms) if perms and len(perms) == len(decisive) else None,
        "p_contra": min(contra, default=1.0),
        "n": _n(comps),
    }


def _n(comps: list[dict[str, Any]]) -> int:
    return min((min(c["n"]) for c in comps), default=0)


def _waiting(comps: list[dict[str, Any]]) -> list[str]:
    """The comparisons with fewer than 2 pairs while others have more: a claim needs them all."""
    short = [c for c in comps if min(c["n"]) < 2]
    if len(short) == len(comps):
        return []
    return list(dict.fromkeys(f"{c['select']} vs {c['baseline'] or 'the value'}" for c in short))


def _reason(
    phase: str,
    s: Mapping[str, Any],
    claim_seeds: list[int],
    note: str | None,
    comps: list[dict[str, Any]],
) -> str:
    if s["verdict"] not in ("inconclusive",):
        return ""
    if note:
        return note
    if s["n"] < 2:
        waiting = _waiting(comps)
        lead = f"waiting for {'; '.join(waiting)}: " if waiting else ""
        if phase == "confirmatory":
            seeds = ", ".join(map(str, claim_seeds))
            return (
                f"{lead or 'no confirmatory result yet: '}fewer than 2 pairs of the "
                f"registered seeds ({seeds}) ran after the registration"
            )
        return f"{lead}fewer than 2 finished seeds per group"
    if s["n"] < MIN_DECIDING_N:
        return (
            f"n = {s['n']}: the sign-flip test's smallest p is 1/{2 ** s['n']} > 0.05, so the "
            "registered rule cannot decide"
        )
    return "the registered tests do not reach the level"


def claim_results(runs: StudyRuns, figs: list[Figure]) -> list[dict[str, Any]]:
    """Every claim of ``figs`` with per-phase components, Holm-adjusted p and verdicts.

    The Holm family is every paper claim of the study, whichever figures ``figs`` holds, so a
    verdict does not change with the figures a report or page asks for."""
    reg = runs.study.registration
    alpha = reg.alpha if reg is not None else 0.05
    shown = {f.id for f in figs}
    out: list[dict[str, Any]] = []
    for fig in runs.study.figures:
        for claim in fig.claims:
            if fig.id not in shown and claim.family != "paper":
                continue
            phases, note = _claim_components(runs, fig, claim, alpha)
            out.append(
                {
                    "claim": claim,
                    "fig": fig,
                    "phases": phases,
                    "note": note,
                    "summary": {p: _summary(claim, phases[p], alpha) for p in PHASES},
                }
            )
    for phase in PHASES:
        paper = [c for c in out if c["claim"].family == "paper"]  # checks stay unadjusted
        hold = stats.holm([c["summary"][phase]["p_t"] for c in paper])
        contra = stats.holm([c["summary"][phase]["p_contra"] for c in paper])
        for c, h, k in zip(paper, hold, contra, strict=True):
            s = c["summary"][phase]
            s["p_holm"], s["p_contra_holm"] = h, k
            if k <= alpha:
                s["verdict"] = "contradicted"
            elif h <= alpha:
                s["verdict"] = "holds"
            else:
                s["verdict"] = "inconclusive"
    return [_claim_dict(c, runs, alpha) for c in out if c["fig"].id in shown]


def _code_versions(runs: StudyRuns, fig: Figure, claim: Claim) -> dict[str, int]:
    """Code version -> finished confirmatory runs of the claim's configs it trained: the runs a
    claim compares should come from one learning code (a benchmark claim has none)."""
    if claim.bench is not None:
        return {}
    seeds = set(runs.study.claim_seeds(claim))
    out: dict[str, int] = {}
    for flt in [*claim.select, *claim.baseline]:
        for seed, run in runs.of(resolve(fig, flt, claim_task(fig))).items():
            if run["status"] == "succeeded" and seed in seeds and runs.confirmatory(run):
                v = run.get("code_version") or "unknown"
                out[v] = out.get(v, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def _claim_dict(c: Mapping[str, Any], runs: StudyRuns, alpha: float) -> dict[str, Any]:
    claim: Claim = c["claim"]
    seeds = runs.study.claim_seeds(claim)
    conf, post = c["summary"]["confirmatory"], c["summary"]["post_hoc"]
    names = [m.name for m in claim.measure_list()]
    return {
        "id": claim.id,
        "figure": c["fig"].id,
        "text": claim.text,
        "family": claim.family,
        "expect": claim.expect,
        "statistic": ", ".join(names),
        "measures": names,
        "metric": _metric(claim, c["fig"]),
        "ratio": claim.ratio,
        "reference": claim.reference,
        "rule": claim.rule,
        "seeds": seeds,
        "alpha": alpha,
        "bench": claim.bench,
        "by_construction": claim.by_construction,
        "code_versions": _code_versions(runs, c["fig"], claim),
        "pairs": c["phases"]["confirmatory"],
        "post_hoc_pairs": c["phases"]["post_hoc"],
        "verdict": conf["verdict"],
        "reason": _reason("confirmatory", conf, seeds, c["note"], c["phases"]["confirmatory"])
        or None,
        "waiting": _waiting(c["phases"]["confirmatory"]),
        "p_t": conf["p_t"],
        "p_perm": conf["p_perm"],
        "p_holm": conf.get("p_holm"),
        "p_contra_holm": conf.get("p_contra_holm"),
        "n": conf["n"],
        "post_hoc": {
            **{k: post.get(k) for k in ("verdict", "p_t", "p_perm", "p_holm", "p_contra_holm")},
            "n": post["n"],
            "reason": _reason("post_hoc", post, seeds, c["note"], c["phases"]["post_hoc"]) or None,
            "waiting": _waiting(c["phases"]["post_hoc"]),
        },
    }


def _metric(claim: Claim, fig: Figure) -> str | None:
    curve = any(
        m.statistic not in GRID_STATISTICS and m.statistic != "wall_time"
        for m in claim.measure_list()
    )
    if not curve:
        return None
    fig_metric = fig.metric if fig.metric in ("test_success", "safe_success") else None
    return claim.metric or fig_metric or "test_success"
