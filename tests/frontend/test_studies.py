"""`ugarl study` end to end on a real server with a real worker, and the Studies page.

The smoke study (studies/smoke.toml: every figure kind and statistic, 4 configs x 2 seeds of
300 steps) is run through the CLI twice (the second run submits nothing), trained by the
server's worker, reported (every figure file, a verdict per claim, rebuilt from its CSV
snapshot without the API), and drawn by the Studies page with the same numbers.
"""

from __future__ import annotations

import csv
import subprocess
import time
from pathlib import Path

import pytest

from tests.support.server import LiveServer, ugarl_command
from worker.study.load import load_study

from .conftest import screenshot

pytestmark = pytest.mark.browser

VERDICTS = {"holds", "contradicted", "inconclusive"}


def ugarl(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*ugarl_command(), *args], capture_output=True, text=True, timeout=120, check=False
    )


@pytest.fixture(scope="module")
def smoke(server: LiveServer) -> dict[str, str]:
    """The smoke study submitted twice and trained to the end."""
    first = ugarl("study", "run", "smoke", "--api", server.url)
    assert first.returncode == 0, first.stderr
    second = ugarl("study", "run", "smoke", "--api", server.url)
    assert second.returncode == 0, second.stderr
    with server.client() as api:
        deadline = time.monotonic() + 150
        while True:
            runs = api.get("/runs", params={"tag": "study:smoke", "limit": 100}).json()["runs"]
            statuses = [r["status"] for r in runs]
            if statuses and all(s == "succeeded" for s in statuses):
                break
            bad = [r for r in runs if r["status"] in ("failed", "cancelled")]
            assert not bad, bad[0].get("error")
            if time.monotonic() > deadline:
                pytest.fail(f"smoke study not done: {statuses}\n{server.log()}")
            time.sleep(0.5)
    return {"first": first.stdout, "second": second.stdout}


def test_study_run_twice_submits_once(server: LiveServer, smoke: dict[str, str]) -> None:
    assert "8 run(s) submitted" in smoke["first"]
    assert "0 run(s) submitted" in smoke["second"]
    with server.client() as api:
        runs = api.get("/runs", params={"tag": "study:smoke", "limit": 100}).json()["runs"]
        assert len(runs) == 8
        keys = {
            (
                r["config"]["task"],
                r["config"]["critic"],
                r["config"]["dropout"],
                r["config"]["seed"],
            )
            for r in runs
        }
        assert len(keys) == 8
        # The page's launch button goes through the same plan: nothing more to queue.
        launched = api.post("/studies/smoke/launch")
        assert launched.status_code == 201 and launched.json()["runs"] == []
        # The heatmap run carries every figure that draws its config.
        mc = next(
            r
            for r in runs
            if r["config"]["critic"] == "mc_dropout" and r["config"]["dropout"] == 0.1
        )
        assert {"figure:heat", "figure:curves", "figure:table"} <= set(mc["tags"])
    status = ugarl("study", "status", "smoke", "--api", server.url)
    assert status.returncode == 0 and "8/8 runs done" in status.stdout


def test_report_writes_every_figure_and_a_verdict_per_claim(
    server: LiveServer, smoke: dict[str, str], tmp_path: Path
) -> None:
    out = tmp_path / "report"
    res = ugarl("study", "report", "smoke", "--api", server.url, "--out", str(out))
    assert res.returncode == 0, res.stderr
    study = load_study("smoke")
    for fig in study.figures:
        if fig.kind != "table":
            png = out / f"{fig.id}.png"
            assert png.stat().st_size > 10_000, png
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    md = (out / "report.md").read_text()
    claims = list(csv.DictReader((out / "claims.csv").open()))
    for _, claim in study.claims():
        rows = [r for r in claims if r["claim"] == claim.id]
        assert rows and rows[0]["claim_verdict"] in VERDICTS, claim.id
        assert f"`{claim.id}`" in md
    curves = list(csv.DictReader((out / "curves.csv").open()))
    assert {r["figure"] for r in curves} == {"curves", "panels"}
    # Both seeds finished: every claim has an interval (smoke numbers, not a result).
    assert all(r["ci_low"] != "" for r in claims), claims
    # Rebuilt from the snapshot alone: the same numbers.
    again = tmp_path / "again"
    res = ugarl("study", "report", "smoke", "--from", str(out / "data"), "--out", str(again))
    assert res.returncode == 0, res.stderr
    assert (again / "claims.csv").read_text() == (out / "claims.csv").read_text()
    assert (again / "curves.csv").read_text() == (out / "curves.csv").read_text()
    code = next(ln for ln in md.splitlines() if ln.startswith("Code that trained"))
    assert code in (again / "report.md").read_text()  # the snapshot keeps each run's version
    # The service computes the same claims from its database.
    with server.client() as api:
        body = api.get("/studies/smoke").json()
    for c in body["claims"]:
        rows = [r for r in claims if r["claim"] == c["id"]]
        assert [r["pair_verdict"] for r in rows] == [p["verdict"] for p in c["pairs"]]
        for r, p in zip(rows, c["pairs"], strict=True):
            assert float(r["estimate"]) == pytest.approx(p["estimate"])
            assert float(r["ci_low"]) == pytest.approx(p["low"])


def test_studies_page_draws_the_finished_study(page, server: LiveServer, smoke) -> None:
    with server.client() as api:
        body = api.get("/studies/smoke").json()
    page.goto("/#/studies")
    page.click('[data-study="smoke"]')
    page.wait_for_selector("[data-done]")
    assert page.inner_text("[data-done]").strip() == "8 / 8"
    (version,) = body["progress"]["code_versions"]  # one server trained them all
    assert f"{version} (8 runs)" in page.inner_text("[data-versions]")
    # Heatmaps: one row (MC Dropout) x three episodes, all drawn.
    page.wait_for_function(
        "document.querySelectorAll('#fig-heat .heat-cell[data-drawn=\"1\"] .main-svg').length >= 3"
    )
    # Panels: two, each with its line and band.
    page.wait_for_function(
        "[...document.querySelectorAll('#fig-panels .study-panel[data-lines=\"1\"]')]"
        ".filter((e) => e.querySelector('.main-svg')).length == 2"
    )
    assert page.locator("#fig-curves .study-panel .scatterlayer .trace").count() == 4
    # Each line's legend entry is the API's (label and n, as in the report's figures).
    legends = page.locator("#fig-curves .study-panel .legendtext").all_text_contents()
    curves = next(f for f in body["figures"] if f["id"] == "curves")
    wanted = [line["legend"] for p in curves["panels"] for line in p["lines"] if line["x"]]
    assert sorted(legends) == sorted(wanted) and all("(n=" in t for t in legends)
    assert page.locator("#fig-table tr[data-critic]").count() == 2
    for c in body["claims"]:
        claim = page.locator(f'.fig-claims [data-claim="{c["id"]}"]')
        assert claim.locator("p [data-verdict]").first.get_attribute("data-verdict") == c["verdict"]
        first = c["pairs"][0]
        shown = float(claim.locator("[data-estimate]").first.inner_text())
        assert shown == pytest.approx(first["estimate"], rel=5e-3, abs=1e-9)
    screenshot(page, "studies")
    page.click("#study-launch")
    page.wait_for_selector("text=Every run of the study is already there")


def test_launch_queues_only_the_missing_seeds(server: LiveServer, smoke) -> None:
    """Widening the seeds queues exactly the new (config, seed) pairs, each once."""
    with server.client() as api:
        first = api.post("/studies/smoke/launch", params={"seeds": "0:3"})
        assert first.status_code == 201, first.text
        runs = first.json()["runs"]
        try:
            assert sorted(r["config"]["seed"] for r in runs) == [2, 2, 2, 2]
            assert all("study:smoke" in r["tags"] for r in runs)
            again = api.post("/studies/smoke/launch", params={"seeds": "0:3"})
            assert again.json()["runs"] == []
            bad = api.post("/studies/smoke/launch", params={"seeds": "a:b"})
            assert bad.status_code == 422 and bad.json()["detail"][0]["loc"] == ["query", "seeds"]
            assert api.get("/studies/nope").status_code == 404
        finally:
            for r in runs:
                api.post(f"/runs/{r['id']}/cancel")
