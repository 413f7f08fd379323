"""Compare maths (alignment on env steps, mean/std/bootstrap CI across seeds, moving
average) against explicit reference implementations written with loops."""

from __future__ import annotations

import statistics
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import pytest

from backend.storage.compare import aggregate, align, trailing_mean
from tests.support.records import episode_row, eval_row
from tests.support.server import LiveServer

# --- explicit references ------------------------------------------------------------


def ref_smooth(y: Sequence[float], window: int) -> list[float]:
    if window <= 1:
        return list(y)
    return [statistics.fmean(y[max(0, i - window + 1) : i + 1]) for i in range(len(y))]


def ref_align(
    series: Sequence[tuple[Sequence[float], Sequence[float]]],
) -> tuple[list[float], list[list[float]]]:
    """x = union of points; per x each run's value at its last point <= x (within its span)."""
    xs = sorted({v for x, _ in series for v in x})
    cols = []
    for X in xs:
        vals = []
        for x, y in series:
            if len(x) and x[0] <= X <= x[-1]:
                j = max(i for i in range(len(x)) if x[i] <= X)
                vals.append(y[j])
            else:
                vals.append(None)
        cols.append(vals)
    return xs, cols


def ref_stats(col: Sequence[float | None]) -> tuple[float, float, int]:
    vals = [v for v in col if v is not None]
    std = statistics.stdev(vals) if len(vals) > 1 else 0.0
    return statistics.fmean(vals), std, len(vals)


def ref_ci_aligned(
    cols: Sequence[Sequence[float]], n_boot: int = 1000
) -> list[tuple[float, float]]:
    """The documented bootstrap when every run is defined everywhere (one validity pattern)."""
    k = len(cols[0])
    rng = np.random.default_rng(0)
    counts = rng.multinomial(k, [1.0 / k] * k, size=n_boot)
    out = []
    for col in cols:
        boot = [sum(c * v for c, v in zip(counts[b], col, strict=True)) / k for b in range(n_boot)]
        lo, hi = np.percentile(boot, [2.5, 97.5])
        out.append((float(lo), float(hi)))
    return out


# --- unit tests of backend.storage.compare ----------------------------------------


def test_trailing_mean_matches_reference() -> None:
    y = np.random.default_rng(3).normal(size=137)
    for w in (0, 1, 2, 5, 50, 500):
        np.testing.assert_allclose(
            trailing_mean(y, w), ref_smooth(list(y), w), rtol=1e-12, atol=1e-12
        )


def test_align_matches_reference() -> None:
    series = [
        (np.array([50.0, 100, 150, 200]), np.array([0.0, 1, 2, 3])),
        (np.array([40.0, 80, 120]), np.array([10.0, 20, 30])),  # other step size, shorter
        (np.array([100.0, 300]), np.array([5.0, 6])),  # starts late, sparse
        (np.empty(0), np.empty(0)),  # no data yet
    ]
    xs, values = align(series)
    ref_x, ref_cols = ref_align([(list(x), list(y)) for x, y in series])
    assert xs.tolist() == ref_x
    for j, col in enumerate(ref_cols):
        got = [None if np.isnan(v) else v for v in values[:, j]]
        assert got == col, (ref_x[j], got, col)


def test_mean_std_n_with_missing_values() -> None:
    values = np.array(
        [[1.0, 2.0, np.nan, 4.0], [3.0, np.nan, np.nan, 8.0], [5.0, 6.0, 7.0, np.nan]]
    )
    agg = aggregate(values)
    for j in range(values.shape[1]):
        mean, std, n = ref_stats([None if np.isnan(v) else v for v in values[:, j]])
        assert agg["n"][j] == n
        assert agg["mean"][j] == pytest.approx(mean)
        assert agg["std"][j] == pytest.approx(std)
        assert agg["ci_low"][j] <= agg["mean"][j] <= agg["ci_high"][j]


def test_bootstrap_ci_matches_documented_procedure() -> None:
    values = np.random.default_rng(7).random((5, 12))
    agg = aggregate(values)
    ref = ref_ci_aligned(values.T.tolist())
    np.testing.assert_allclose(agg["ci_low"], [lo for lo, _ in ref], rtol=1e-12)
    np.testing.assert_allclose(agg["ci_high"], [hi for _, hi in ref], rtol=1e-12)
    again = aggregate(values)  # seeded: the same answer every time
    np.testing.assert_array_equal(again["ci_low"], agg["ci_low"])


def test_bootstrap_ci_agrees_with_classic_resampling() -> None:
    """Independent check: index resampling with many draws gives the same interval."""
    values = np.array([[0.1], [0.4], [0.35], [0.8], [0.55], [0.2], [0.9], [0.6]])
    agg = aggregate(values)
    rng = np.random.default_rng(123)
    idx = rng.integers(0, len(values), size=(200_000, len(values)))
    lo, hi = np.percentile(values[idx, 0].mean(axis=1), [2.5, 97.5])
    assert agg["ci_low"][0] == pytest.approx(lo, abs=0.02)
    assert agg["ci_high"][0] == pytest.approx(hi, abs=0.02)


def test_constant_values_have_a_point_interval() -> None:
    agg = aggregate(np.full((4, 3), 0.5))
    np.testing.assert_allclose(agg["ci_low"], 0.5)
    np.testing.assert_allclose(agg["ci_high"], 0.5)
    np.testing.assert_allclose(agg["std"], 0.0)


# --- through the API ----------------------------------------------------------------


@pytest.fixture(scope="module")
def server(store: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    s = LiveServer(tmp_path_factory.mktemp("compare"))
    s.start()
    yield s
    s.stop()


@pytest.fixture(scope="module")
def data(server: LiveServer) -> dict[str, Any]:
    """Two configs x three seeds with different step sizes, lengths and values."""
    rng = np.random.default_rng(0)
    out: dict[str, Any] = {"runs": {}, "series": {}}
    with server.client() as api:
        for dropout in (0.1, 0.2):
            body = {
                "config": {"task": "reach_2d", "critic": "mc_dropout", "dropout": dropout},
                "seeds": [0, 1, 2],
            }
            for run in api.post("/runs", json=body).json()["runs"]:
                rid = run["id"]
                seed = run["config"]["seed"]
                claimed = api.post("/worker/claim", json={"worker": "w"}).json()
                assert claimed["run"]["id"] == rid
                step = 50 if seed != 1 else 40  # seed 1 has other episode lengths
                n = 30 + 5 * seed  # and the runs differ in length
                success = rng.random(n).round(3).tolist()
                episodes = [episode_row(e, step, success=success[e]) for e in range(n)]
                evals = [
                    eval_row(k, 10 * (k + 1), step * 10 * (k + 1), round(float(rng.random()), 3))
                    for k in range(n // 10)
                ]
                resp = api.post(
                    f"/worker/runs/{rid}/results",
                    json={"worker": "w", "episodes": episodes, "evaluations": evals},
                )
                assert resp.status_code == 200
                out["runs"][rid] = {"dropout": dropout, "seed": seed}
                out["series"][rid] = {
                    "success": ([r["env_steps"] for r in episodes], success),
                    "test_success": (
                        [r["env_steps"] for r in evals],
                        [r["test_success"] for r in evals],
                    ),
                }
    return out


def _check_group(group: dict[str, Any], data: dict[str, Any], metric: str, smooth: int) -> None:
    series = [
        (data["series"][rid][metric][0], ref_smooth(data["series"][rid][metric][1], smooth))
        for rid in group["runs"]
    ]
    xs, cols = ref_align(series)
    assert group["env_steps"] == xs
    for j, col in enumerate(cols):
        mean, std, n = ref_stats(col)
        assert group["n"][j] == n
        assert group["mean"][j] == pytest.approx(mean, rel=1e-9, abs=1e-12)
        assert group["std"][j] == pytest.approx(std, rel=1e-9, abs=1e-12)
        assert group["ci_low"][j] <= group["mean"][j] + 1e-12 <= group["ci_high"][j] + 2e-12
        vals = [v for v in col if v is not None]
        assert min(vals) - 1e-12 <= group["ci_low"][j] and group["ci_high"][j] <= max(vals) + 1e-12
    for s in group["seeds"]:
        x, y = series[group["runs"].index(s["run"])]
        assert s["env_steps"] == x
        np.testing.assert_allclose(s["values"], y, rtol=1e-12)


@pytest.mark.parametrize("smooth", [0, 5, 50])
@pytest.mark.parametrize("metric", ["success", "test_success"])
def test_compare_matches_reference(
    server: LiveServer, data: dict[str, Any], metric: str, smooth: int
) -> None:
    ids = ",".join(map(str, data["runs"]))
    with server.client() as api:
        resp = api.get(
            "/compare",
            params={"runs": ids, "metric": metric, "group_by": "dropout", "smooth": smooth},
        )
    assert resp.status_code == 200, resp.text
    body = resp.json()
    assert body["metric"] == metric and body["group_by"] == ["dropout"]
    assert [g["key"] for g in body["groups"]] == [{"dropout": 0.1}, {"dropout": 0.2}]
    assert body["groups"][0]["label"] == "dropout=0.1"
    for group in body["groups"]:
        assert len(group["runs"]) == 3
        assert group["task"] == "reach_2d"
        _check_group(group, data, metric, smooth)


@pytest.mark.slow
def test_compare_ci_exact_when_aligned(server: LiveServer, data: dict[str, Any]) -> None:
    """Seeds 0 and 2 share step points; over their common span the CI is the documented one."""
    aligned = [
        rid for rid, r in data["runs"].items() if r["seed"] in (0, 2) and r["dropout"] == 0.1
    ]
    with server.client() as api:
        (group,) = api.get(
            "/compare", params={"runs": ",".join(map(str, aligned)), "metric": "success"}
        ).json()["groups"]
    series = [data["series"][rid]["success"] for rid in group["runs"]]
    common = min(len(x) for x, _ in series)  # seed 0 is shorter: both defined up to it
    cols = [[y[j] for _, y in series] for j in range(common)]
    ref = ref_ci_aligned(cols)
    np.testing.assert_allclose(group["ci_low"][:common], [lo for lo, _ in ref], rtol=1e-12)
    np.testing.assert_allclose(group["ci_high"][:common], [hi for _, hi in ref], rtol=1e-12)
    assert group["n"][common:] == [1] * (len(group["n"]) - common)


def test_default_grouping_is_by_differing_fields(server: LiveServer, data: dict[str, Any]) -> None:
    ids = ",".join(map(str, data["runs"]))
    with server.client() as api:
        body = api.get("/compare", params={"runs": ids, "metric": "return"}).json()
        assert body["group_by"] == ["dropout"]  # seeds aggregate; only dropout differs
        by_seed = api.get(
            "/compare", params={"runs": ids, "metric": "return", "group_by": "seed"}
        ).json()
        assert [g["key"]["seed"] for g in by_seed["groups"]] == [0, 1, 2]
        one = api.get("/compare", params={"runs": ids, "metric": "q_mean", "group_by": ""}).json()
        assert len(one["groups"]) == 1 and len(one["groups"][0]["runs"]) == 6
        by_json = api.get("/compare", params={"runs": ids, "metric": "actor_loss"}).json()
        assert all(v == -1.0 for g in by_json["groups"] for v in g["mean"])


def test_compare_by_sweep(server: LiveServer) -> None:
    with server.client() as api:
        sweep = api.post(
            "/sweeps", json={"base": {"task": "reach"}, "grid": {"seed": [0, 1]}}
        ).json()
        body = api.get(
            "/compare", params={"sweep_id": sweep["sweep"]["id"], "metric": "test_success"}
        ).json()
    (group,) = body["groups"]
    assert sorted(group["runs"]) == sorted(r["id"] for r in sweep["runs"])
    assert group["env_steps"] == [] and group["mean"] == []  # no data yet: empty, not an error
