"""The registered analysis end to end on synthetic runs: pairing by seed, the two tests,
Holm across claims, confirmatory runs (registered seeds, started after the commit) against
post hoc ones."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from scipy import stats as ss

from worker.study.load import load_study, parse_study
from worker.study.registration import RegistrationCommit
from worker.study.results import compute
from worker.study.select import resolve
from worker.study.source import CsvSource

COMMITTED = datetime(2026, 12, 20, 14, 0, tzinfo=UTC)
BEFORE, AFTER = "2026-12-19T10:00:00+00:00", "2026-12-20T15:00:00+00:00"
REG = RegistrationCommit("r1", "abc123", COMMITTED)


def _study(bench: str | None = None, rate: float | None = None) -> Any:
    """``rate``: MC at that dropout rate joins the figure and the first claim's baselines."""
    claims: list[dict[str, Any]] = [
        {
            "id": "mc-faster",
            "text": "MC learns faster than NN.",
            "measures": [
                {"statistic": "steps_to_threshold", "threshold": 0.5},
                {"statistic": "auc_first_quarter"},
            ],
            "select": [{"critic": "mc_dropout"}],
            "baseline": {"critic": "nn"},
            "rule": "registered tests, Holm",
        },
        {
            "id": "nn-faster",
            "text": "NN learns faster than MC.",
            "statistic": "auc_first_quarter",
            "select": [{"critic": "nn"}],
            "baseline": {"critic": "mc_dropout"},
            "rule": "registered tests, Holm",
        },
        {
            "id": "mc-check",
            "text": "Check: MC differs from NN.",
            "family": "check",
            "expect": "differ",
            "statistic": "auc",
            "select": [{"critic": "mc_dropout"}],
            "baseline": {"critic": "nn"},
            "rule": "two-sided, unadjusted",
        },
    ]
    if bench:
        claims.append(
            {
                "id": "cost",
                "text": "Ensemble costs 3x MC.",
                "statistic": "wall_time",
                "bench": bench,
                "select": [{"critic": "mc_dropout"}],
                "baseline": {"critic": "nn"},
                "ratio": True,
                "against": 3.0,
                "contradict_below": 3.0,
                "rule": "registered tests on the log ratio",
            }
        )
    sweeps: list[dict[str, Any]] = [
        {"base": {"task": "reach_2d", "steps": 1000}, "grid": {"critic": ["nn", "mc_dropout"]}}
    ]
    lines: list[dict[str, Any]] = [{"critic": "nn"}, {"critic": "mc_dropout"}]
    if rate is not None:
        lines[1]["dropout"] = 0.1
        for c in claims:  # "mc_dropout" alone would now select two configs
            for key in ("select", "baseline"):
                flts = c[key] if isinstance(c[key], list) else [c[key]]
                for flt in flts:
                    flt.setdefault("dropout", 0.1)
        claims[0]["baseline"] = [{"critic": "nn"}, {"critic": "mc_dropout", "dropout": rate}]
        sweeps.append({"base": {"task": "reach_2d", "steps": 1000, "critic": "mc_dropout",
                                "dropout": rate}})  # fmt: skip
    return parse_study(
        {
            "name": "t",
            "title": "t",
            "seeds": [0, 1, 5, 6, 7, 8, 9],
            "registration": {
                "id": "r1",
                "date": "2026-12-20",
                "seeds": [5, 6, 7, 8, 9],
                "rules": "the registered rules",
            },
            "figures": [
                {
                    "id": "f",
                    "title": "f",
                    "kind": "curves",
                    "task": "reach_2d",
                    "steps": 1000,
                    "metric": "test_success",
                    "lines": lines,
                    "sweeps": sweeps,
                    "claims": claims,
                }
            ],
        }
    )


STEPS = np.arange(100, 1001, 100)


def _curve(critic: str, seed: int) -> np.ndarray:
    rate = 400.0 if critic == "mc_dropout" else 600.0
    bump = 0.02 * (seed % 3) if critic == "mc_dropout" else 0.0
    return np.clip(STEPS / rate + bump, 0, 1)


class Synthetic:
    def __init__(self, study: Any) -> None:
        fig = study.figure("f")
        self._runs, self._evals = [], {}
        rid = 0
        for critic in ("nn", "mc_dropout"):
            cfg = resolve(fig, {"critic": critic, "dropout": 0.1})
            for seed in (0, 1, 5, 6, 7, 8, 9):
                rid += 1
                self._runs.append(
                    {
                        "id": rid,
                        "status": "succeeded",
                        "tags": ["study:t"],
                        "config": {**cfg, "seed": seed},
                        "started_at": BEFORE if seed < 5 else AFTER,
                        "finished_at": AFTER,
                    }
                )
                self._evals[rid] = [
                    {"env_steps": int(x), "test_success": float(y)}
                    for x, y in zip(STEPS, _curve(critic, seed), strict=True)
                ]

    def runs(self, tag: str) -> list[dict[str, Any]]:
        return [r for r in self._runs if tag in r["tags"]]

    def evaluations(self, run_id: int) -> list[dict[str, Any]]:
        return self._evals[run_id]

    def wall_time(self, run_id: int) -> float | None:
        return None

    def last_episode(self, run_id: int) -> None:
        return None

    def grid_episodes(self, run_id: int) -> list[int]:
        return []

    def grid(self, run_id: int, episode: int) -> None:
        return None


def _auc_q(critic: str, seed: int) -> float:
    x, y = STEPS[STEPS <= 250], _curve(critic, seed)[STEPS <= 250]
    return float(np.trapezoid(y, x) / (x[-1] - x[0]))


def test_paired_tests_holm_and_phases() -> None:
    study = _study()
    result = compute(study, Synthetic(study), registration=REG)
    claims = {c["id"]: c for c in result["claims"]}
    assert result["registration"]["commit"] == "abc123"
    runs = result["registration"]["runs"]
    assert (runs["after"], runs["before"], runs["first_after"]) == (10, 4, AFTER)
    assert runs["versions"] == {"unknown": 10}
    from worker.study.text import markdown

    md = markdown(study, result, None)
    assert "commit `abc123`" in md and "Run check: 10 finished runs started after" in md
    assert "| `mc-faster` | paper | **holds** (n = 5" in md
    faster = claims["mc-faster"]
    steps, auc = faster["pairs"]
    assert steps["measure"] == "steps_to_0.5" and steps["analysis"] == "paired"
    # NN - MC steps to 0.5: 300 - 200 for every seed; the sign-flip test's floor 1/32.
    assert steps["differences"] == [100.0] * 5 and steps["p_perm"] == 1 / 32
    mc = [_auc_q("mc_dropout", s) for s in (5, 6, 7, 8, 9)]
    nn = [_auc_q("nn", s) for s in (5, 6, 7, 8, 9)]
    assert auc["values"] == {
        str(s): pytest.approx(v) for s, v in zip((5, 6, 7, 8, 9), mc, strict=True)
    }
    ref = ss.ttest_rel(mc, nn, alternative="greater")
    assert auc["p_t"] == pytest.approx(ref.pvalue)
    ci = ss.ttest_rel(mc, nn).confidence_interval(0.95)
    assert (auc["low"], auc["high"]) == (pytest.approx(ci.low), pytest.approx(ci.high))
    # Within a pair the measures are alternatives: the smaller p times 2 (steps to 0.5 has
    # no spread, so its t-test p is 0); Holm over the 2 paper claims.
    assert steps["p_t"] == 0.0
    assert faster["p_t"] == pytest.approx(2 * min(steps["p_t"], auc["p_t"]))
    assert faster["p_holm"] == pytest.approx(min(1.0, 2 * faster["p_t"]))
    assert faster["verdict"] == "holds" and claims["nn-faster"]["verdict"] == "contradicted"
    assert claims["mc-check"]["verdict"] == "differs" and claims["mc-check"]["p_holm"] is None
    # Seeds 0 and 1 ran before the commit: post hoc, and 2 pairs cannot decide.
    post = faster["post_hoc"]
    assert post["n"] == 2 and post["verdict"] == "inconclusive"
    assert "smallest p is 1/4" in post["reason"]
    assert all(set(p["values"]) == {"0", "1"} for p in faster["post_hoc_pairs"])


def test_a_claim_names_the_code_versions_of_its_confirmatory_runs() -> None:
    """Counted over the claim's finished confirmatory runs (seeds 5-9 after the commit; the
    post hoc seeds 0 and 1 are not), flagged when more than one version trained them."""
    from worker.study.text import markdown

    study = _study()
    source = Synthetic(study)
    for run in source._runs:
        late = run["config"]["critic"] == "mc_dropout" and run["config"]["seed"] == 9
        run["code_version"] = "v2" if late else "v1"
    result = compute(study, source, registration=REG)
    claims = {c["id"]: c for c in result["claims"]}
    assert claims["mc-faster"]["code_versions"] == {"v1": 9, "v2": 1}
    md = markdown(study, result, None)
    assert "Code of its confirmatory runs: `v1` (9), `v2` (1): **several versions**." in md


def test_pairs_must_all_hold_and_not_above_needs_every_measure() -> None:
    from worker.study.claims import _summary

    study = _study()
    claim = study.figure("f").claims[0]

    def comp(sel: str, measure: str, p_t: float, p_perm: float) -> dict[str, Any]:
        return {"select": sel, "baseline": "NN", "measure": measure, "p_t": p_t, "p_perm": p_perm,
                "p_t_contra": 1 - p_t, "p_perm_contra": 1.0, "n": [5]}  # fmt: skip

    comps = [comp("a", "m1", 0.001, 1 / 32), comp("a", "m2", 0.2, 0.2),
             comp("b", "m1", 0.004, 1 / 32), comp("b", "m2", 0.01, 0.0625)]  # fmt: skip
    s = _summary(claim, comps, 0.05)
    # Pair a: 2 x 0.001; pair b: m2's sign-flip p 0.0625 > 0.05 so m1 decides: 2 x 0.004.
    assert s["p_t"] == pytest.approx(0.008)
    strict = claim.model_copy(update={"expect": "not_above"})
    assert _summary(strict, comps, 0.05)["p_t"] == 1.0  # a component fails its sign-flip gate
    ok = [comp("a", "m1", 0.001, 1 / 32), comp("a", "m2", 0.03, 1 / 32)]
    assert _summary(strict, ok, 0.05)["p_t"] == pytest.approx(0.03)


def test_without_a_registering_commit_every_run_is_post_hoc() -> None:
    study = _study()
    none = RegistrationCommit("r1", None, None, "not committed")
    result = compute(study, Synthetic(study), registration=none)
    faster = next(c for c in result["claims"] if c["id"] == "mc-faster")
    assert faster["verdict"] == "inconclusive" and "no confirmatory result" in faster["reason"]
    assert faster["post_hoc"]["n"] == 7 and faster["post_hoc"]["verdict"] == "holds"


def test_a_bench_claim_pairs_by_rep(tmp_path) -> None:
    path = tmp_path / "cost.csv"
    rows = ["rep,critic,seconds,started_at"]
    for rep, (nn, mc) in enumerate([(10, 41), (11, 40), (10, 45), (12, 44), (9, 38)]):
        rows += [f"{rep},nn,{nn},{AFTER}", f"{rep},mc_dropout,{mc},{AFTER}"]
    path.write_text("\n".join(rows) + "\n")
    study = _study(bench=str(path))
    cost = next(c for c in compute(study, Synthetic(study), registration=REG)["claims"]
                if c["id"] == "cost")  # fmt: skip
    (pair,) = cost["pairs"]
    ratios = [41 / 10, 40 / 11, 45 / 10, 44 / 12, 38 / 9]
    assert pair["estimate"] == pytest.approx(float(np.exp(np.mean(np.log(ratios)))))
    logs = np.log(ratios) - np.log(3.0)
    assert pair["p_t"] == pytest.approx(ss.ttest_1samp(logs, 0.0, alternative="greater").pvalue)
    assert pair["p_perm"] == 1 / 32 and cost["verdict"] == "holds"


def test_a_claim_short_of_one_comparison_names_it() -> None:
    """A claim needs all its comparisons: with one still without pairs it says which, not
    that none ran (fig4's rate claim while p = 0.5 is still training)."""
    from worker.study.text import markdown

    study = _study(rate=0.3)
    result = compute(study, Synthetic(study), registration=REG)
    faster = {c["id"]: c for c in result["claims"]}["mc-faster"]
    assert [min(p["n"]) for p in faster["pairs"]] == [5, 0, 5, 0]  # measure by baseline
    waits = "MC Dropout p=0.1 vs MC Dropout p=0.3"
    assert faster["verdict"] == "inconclusive" and faster["waiting"] == [waits]
    assert faster["reason"].startswith(f"waiting for {waits}: fewer than 2 pairs")
    md = markdown(study, result, None)
    assert f"| `mc-faster` | paper | **inconclusive** (waiting for {waits}) |" in md
    assert faster["post_hoc"]["waiting"] == [waits]  # seeds 0 and 1: p = 0.3 has none either
    # Where no comparison, or every one, has pairs, there is nothing to wait for in particular.
    plain = compute(_study(), Synthetic(_study()), registration=REG)["claims"][0]
    assert plain["waiting"] == [] and plain["post_hoc"]["waiting"] == []


REGISTERED = Path(__file__).resolve().parents[3] / "docs" / "reproduction" / "registered" / "data"
KEYS = ("verdict", "reason", "p_t", "p_holm", "p_contra_holm", "post_hoc")


@pytest.mark.slow
def test_a_verdict_does_not_change_with_the_figures_or_seeds_asked_for() -> None:
    """The Holm family is every paper claim of the study, also under ``--only`` (adjusted over
    fig4's four claims alone, ensemble cost read contradicted; over all twelve, inconclusive),
    and a claim is decided on the seeds its rule names, also under ``--seeds``."""
    study = load_study("paper")
    source = CsvSource(REGISTERED)
    everything = {c["id"]: c for c in compute(study, source)["claims"]}
    some = compute(study, source, only=["fig4"])["claims"]
    assert [c["id"] for c in some] == [
        c["id"] for c in everything.values() if c["figure"] == "fig4"
    ]
    for c in some:
        assert {k: c[k] for k in KEYS} == {k: everything[c["id"]][k] for k in KEYS}, c["id"]
    for seeds in ([5, 6, 7], [0, 1, 2, 3, 4]):
        for c in compute(study, source, seeds=seeds)["claims"]:
            assert {k: c[k] for k in (*KEYS, "n")} == {
                k: everything[c["id"]][k] for k in (*KEYS, "n")
            }, (seeds, c["id"])
