"""The Studies page on the registered study restored from its committed snapshot (a real
server on the restored database): each long run's row is the API's."""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import pytest

from backend.restore import restore_snapshot
from tests.support.server import REPO, LiveServer

pytestmark = pytest.mark.browser

SNAPSHOT = REPO / "docs" / "reproduction" / "registered" / "data"


@pytest.fixture(scope="module")
def restored(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    tmp: Path = tmp_path_factory.mktemp("restored")
    url = f"sqlite:///{tmp / 'experiments.db'}"
    restore_snapshot(SNAPSHOT, url)
    srv = LiveServer(tmp / "lab", database_url=url).start()
    yield srv
    srv.stop()


def test_the_studies_page_lists_each_long_run_as_the_api_does(browser, restored) -> None:
    with restored.client() as api:
        body = api.get("/studies/paper").json()
    fig4 = next(f for f in body["figures"] if f["id"] == "fig4")
    want = [(r["run_id"], r["reading"]) for p in fig4["panels"] for r in p["runs"]]
    # Restored: finished runs come back with their rows, unfinished ones queued from scratch.
    assert want and {"at the ceiling", "not learnt"} <= {reading for _, reading in want}
    ctx = browser.new_context(viewport={"width": 1440, "height": 900}, base_url=restored.url)
    try:
        page = ctx.new_page()
        page.set_default_timeout(60_000)
        page.goto("/#/studies/paper")
        rows = page.locator("#fig-fig4 .study-runs-table tr[data-run]")
        rows.first.wait_for()
        got = [
            (int(r.get_attribute("data-run") or 0), r.get_attribute("data-reading"))
            for r in rows.all()
        ]
        assert got == want
        # A finished run that never reached a level says so.
        unlearnt = next(run for run, reading in want if reading == "not learnt")
        row = page.locator(f'#fig-fig4 .study-runs-table tr[data-run="{unlearnt}"]')
        assert row.inner_text().count("never") == 2
    finally:
        ctx.close()
