"""The dashboard end to end: real server, real worker, real Chromium.

Each test drives the UI as a person would (forms, buttons, the slider) and
checks what is on screen and in the Plotly traces; screenshots of every view
land in artifacts/screenshots/.
"""

# Inline JavaScript and Markdown read better unwrapped.
# ruff: noqa: E501

from __future__ import annotations

import json
import math
import re
import subprocess

import pytest

from tests.support.server import LiveServer, ugarl_command

from .conftest import TINY, screenshot

pytestmark = [pytest.mark.browser, pytest.mark.slow]

RUN_TIMEOUT_MS = 180_000  # a tiny run takes seconds; the machine is shared


def fill_tiny(page) -> None:
    page.click("button[data-preset='tiny']")
    for name, value in TINY.items():
        el = page.locator(f"#f-{name}")
        if el.evaluate("e => e.tagName") == "SELECT":
            assert el.input_value() == str(value)
        else:
            assert float(el.input_value()) == float(value), name


def status_of_row(page, run_id: int) -> str:
    return page.get_attribute(f"tr[data-id='{run_id}']", "data-status") or ""


def plot_data(page, selector: str) -> list[dict]:
    return page.evaluate(
        """(sel) => (document.querySelector(sel).data || []).map((t) => ({
              name: t.name, type: t.type, fill: t.fill || null, meta: t.meta || null,
              x: Array.from(t.x || []), y: Array.from(t.y || [])}))""",
        selector,
    )


def test_launch_run_from_form_and_watch_it_finish(page, server) -> None:
    page.goto("/#/new")
    page.wait_for_selector("#run-form")
    # the form is built from the schema: every field with its default and description
    schema = server.client().get("/schema").json()
    for name, prop in schema["properties"].items():
        field = page.locator(f".field[data-name='{name}']")
        assert field.count() == 1, name
        if prop.get("description"):
            assert prop["description"][:30] in field.locator(".hint").text_content()
    assert page.locator("#f-task option").count() == len(schema["properties"]["task"]["enum"])
    assert page.get_attribute("#f-hidden", "max") == str(schema["properties"]["hidden"]["maximum"])
    fill_tiny(page)
    screenshot(page, "new_run_form")

    with page.expect_response(
        lambda r: r.url.endswith("/api/runs") and r.request.method == "POST"
    ) as resp:
        page.click("#submit-btn")
    assert resp.value.status == 201, resp.value.text()
    created = resp.value.json()["runs"][0]
    assert created["status"] == "queued"
    run_id = created["id"]
    assert created["config"]["steps"] == 300 and created["config"]["grid_size"] == 16

    # the detail page follows the run live (no reload: the marker survives)
    page.wait_for_url(re.compile(rf".*#/runs/{run_id}$"))
    page.wait_for_selector("#d-title .badge")
    page.evaluate("window.__noReload = true")
    page.evaluate(
        """(id) => { window.__seen = [];
             const rec = () => { const b = document.querySelector('#d-title .badge');
               if (b) { const s = b.dataset.status; if (window.__seen[window.__seen.length - 1] !== s) window.__seen.push(s); } };
             rec(); new MutationObserver(rec).observe(document.querySelector('#d-title'), {childList: true, subtree: true}); }""",
        run_id,
    )
    page.wait_for_selector("#d-title .badge[data-status='succeeded']", timeout=RUN_TIMEOUT_MS)
    assert page.evaluate("window.__noReload") is True
    seen = page.evaluate("window.__seen")
    assert seen[0] in ("queued", "running") and seen[-1] == "succeeded", seen

    # its curves are drawn: test success at the evaluation epochs
    page.wait_for_function(
        "() => { const d = document.querySelector('#p-success').data; return d && d[1] && d[1].x.length >= 3; }"
    )
    traces = plot_data(page, "#p-success")
    test = next(t for t in traces if t["name"] == "test success")
    assert (
        all(0 <= y <= 1 for y in test["y"])
        and test["x"] == sorted(test["x"])
        and test["x"][-1] == 300
    )
    page.wait_for_selector("#heat-1 .hm, #heat-1 .heatmaplayer, #heat-1 image", state="attached")
    screenshot(page, "run_detail")

    # the runs table shows it succeeded with its latest test success and a full bar
    page.goto("/#/runs")
    row = page.locator(f"tr[data-id='{run_id}']")
    row.wait_for()
    assert status_of_row(page, run_id) == "succeeded"
    assert re.fullmatch(r"\d+%", row.locator(".col-success").inner_text().strip())
    assert row.locator(".progress").get_attribute("aria-valuenow") == "100"
    assert "reach_2d" in row.inner_text() and "mc_dropout" in row.inner_text()
    screenshot(page, "runs")


def _succeeded_run(server, critic: str = "mc_dropout") -> dict:
    with server.client() as api:
        runs = api.get(
            "/runs",
            params={"status": "succeeded", "task": "reach_2d", "critic": critic, "limit": 1},
        ).json()["runs"]
        if runs:
            return runs[0]
        run = api.post("/runs", json={"config": {**TINY, "critic": critic}}).json()["runs"][0]
        import time

        deadline = time.monotonic() + RUN_TIMEOUT_MS / 1000
        while time.monotonic() < deadline:
            r = api.get(f"/runs/{run['id']}").json()
            if r["status"] in ("succeeded", "failed", "cancelled"):
                assert r["status"] == "succeeded", r
                return r
            time.sleep(0.5)
    pytest.fail("the tiny run did not finish")


def test_heatmap_slider_and_risk_map(page, server) -> None:
    run = _succeeded_run(server)
    page.goto(f"/#/runs/{run['id']}")
    page.wait_for_selector("#ep-slider")
    page.wait_for_function("() => document.querySelector('#heat-1').data")
    heat = page.evaluate(
        """() => { const t = document.querySelector('#heat-1').data[0];
             return {type: t.type, z: t.z.map((r) => Array.from(r)), zmin: t.zmin, zmax: t.zmax}; }"""
    )
    assert heat["type"] == "heatmap"
    assert len(heat["z"]) == TINY["grid_size"] and all(
        len(r) == TINY["grid_size"] for r in heat["z"]
    )
    flat = [v for r in heat["z"] for v in r]
    assert all(isinstance(v, (int, float)) and math.isfinite(v) for v in flat)
    assert heat["zmin"] <= min(flat) and heat["zmax"] >= max(flat)
    n_frames = int(page.get_attribute("#ep-slider", "max")) + 1
    assert n_frames == TINY["steps"] // 50  # 2-D tasks: one grid per episode

    # markers: initial gripper (blue) and chosen goal (red) drawn over the plot at their coordinates
    init = page.locator("#heat-1 + .m-init")
    assert init.is_visible() and float(init.get_attribute("data-x")) > 0
    goal = page.locator(".heat-box:has(#heat-1) .m-goal")
    assert goal.get_attribute("data-x") is not None
    assert (
        page.evaluate("() => (document.querySelector('#heat-1').layout.shapes || []).length") == 0
    )

    # moving the slider changes the frame: z changes, colour range stays fixed
    before = json.dumps(heat["z"])
    slider = page.locator("#ep-slider")
    slider.focus()
    page.keyboard.press("Home")
    page.wait_for_function("() => document.querySelector('#heat-1').dataset.frame === '0'")
    after = page.evaluate(
        "() => document.querySelector('#heat-1').data[0].z.map((r) => Array.from(r))"
    )
    assert json.dumps(after) != before
    zr = page.evaluate(
        "() => { const t = document.querySelector('#heat-1').data[0]; return [t.zmin, t.zmax]; }"
    )
    assert zr == [heat["zmin"], heat["zmax"]]
    assert page.inner_text("#ep-label").startswith("episode 0 ")
    page.keyboard.press("ArrowRight")
    page.wait_for_function("() => document.querySelector('#heat-1').dataset.frame === '1'")

    # the chosen goal follows the episode
    goals = set()
    for _ in range(n_frames - 1):
        goals.add(goal.get_attribute("data-x"))
        page.keyboard.press("ArrowRight")
    assert len(goals) > 1

    # a second run side by side at the same episode (MC Dropout vs Deep Ensemble)
    other = _succeeded_run(server, critic="ensemble")
    page.goto("/#/runs")
    page.wait_for_selector("#runs-body table")
    page.goto(f"/#/runs/{run['id']}")
    page.wait_for_selector("#ep-slider")
    page.wait_for_selector(f"#other-run option[value='{other['id']}']", state="attached")
    page.select_option("#other-run", str(other["id"]))
    page.wait_for_function("() => document.querySelector('#heat-2').data")
    assert page.is_visible("#heat-2-panel")
    assert "ensemble" in page.evaluate("() => document.querySelector('#heat-2').layout.title.text")
    page.locator("#ep-slider").focus()
    page.keyboard.press("Home")
    page.wait_for_function("() => document.querySelector('#heat-2').dataset.episode === '0'")
    page.keyboard.press("ArrowRight")
    page.wait_for_function("() => document.querySelector('#heat-2').dataset.episode === '1'")
    screenshot(page, "run_detail_side_by_side")

    # play runs through the frames to the end
    page.click("#play-btn")
    page.wait_for_function(
        f"() => document.querySelector('#heat-1').dataset.frame === '{n_frames - 1}'",
        timeout=20_000,
    )

    # Table II as a map: the four quadrants, every cell classified
    page.wait_for_selector("#risk-plot")
    legend = page.inner_text("#risk-legend")
    for label in (
        "Safe area",
        "Avoided: low reward",
        "Active exploration",
        "Avoided: high uncertainty",
    ):
        assert label in legend
    codes = page.evaluate("() => document.querySelector('#risk-plot').data[0].z.flat()")
    assert len(codes) == TINY["grid_size"] ** 2 and all(c in range(8) for c in codes)
    # no obstacle on reach_2d: nothing is high risk (codes 1, 3 and their light variants 5, 7)
    assert not {1, 3, 5, 7} & set(codes)
    screenshot(page, "run_detail_heatmap")


def test_sweep_of_two_seeds_and_compare_band(page, server) -> None:
    page.goto("/#/new")
    page.wait_for_selector("#run-form")
    page.click("button[data-mode='sweep']")
    fill_tiny(page)
    # the range text goes to the server as typed; its parse (stop excluded) gives the count
    page.fill("#g-seed", "0:2")
    page.wait_for_function("() => document.querySelector('#sweep-count').textContent === '2'")
    page.wait_for_function(
        "() => /server: 2 valid/.test(document.querySelector('#sweep-server').textContent)"
    )
    page.fill("#g-seed", "0:5")
    page.wait_for_function("() => document.querySelector('#sweep-count').textContent === '5'")
    page.fill("#g-seed", "0:2")
    page.fill("#run-tags", "ui-sweep")
    page.wait_for_function("() => document.querySelector('#sweep-count').textContent === '2'")
    screenshot(page, "new_sweep_form")
    with page.expect_response(
        lambda r: r.url.endswith("/api/sweeps") and r.request.method == "POST"
    ) as resp:
        page.click("#submit-btn")
    body = resp.value.json()
    assert resp.value.status == 201 and len(body["runs"]) == 2
    ids = sorted(r["id"] for r in body["runs"])
    assert sorted(r["config"]["seed"] for r in body["runs"]) == [0, 1]

    # the runs view filtered by the sweep; both finish live
    page.wait_for_url(re.compile(rf".*#/runs\?sweep={body['sweep']['id']}$"))
    for rid in ids:
        page.wait_for_selector(
            f"tr[data-id='{rid}'][data-status='succeeded']", timeout=RUN_TIMEOUT_MS
        )
    assert page.locator(".runs-table tbody tr").count() == 2
    # the sweep banner: its grid, live status counts, sweep-wide actions
    page.wait_for_function(
        "() => /2 succeeded/.test(document.querySelector('#sweep-banner').textContent)",
        timeout=30_000,
    )
    assert f"Sweep #{body['sweep']['id']}" in page.inner_text("#sweep-banner")
    assert (
        page.get_attribute("#sweep-banner a:has-text('Compare all')", "href")
        == f"#/compare?sweep={body['sweep']['id']}"
    )
    screenshot(page, "runs_sweep")

    # sortable headers reorder the rows shown
    def order():
        return [
            int(x)
            for x in page.eval_on_selector_all(
                ".runs-table tbody tr", "rs => rs.map((r) => r.dataset.id)"
            )
        ]

    assert order() == [ids[1], ids[0]]  # newest first
    page.click("th[data-sort='seed']")
    assert (
        order() == [ids[0], ids[1]]
        and page.get_attribute("th[data-sort='seed']", "aria-sort") == "ascending"
    )
    page.click("th[data-sort='seed']")
    assert order() == [ids[1], ids[0]]
    page.check("#check-all")
    assert page.inner_text("#compare-btn") == "Compare 2 runs"
    page.click("#compare-btn")
    page.wait_for_url(re.compile(rf".*#/compare\?runs={ids[0]},{ids[1]}"))
    page.wait_for_function("() => document.querySelector('#cmp-plot').dataset.drawn")

    traces = plot_data(page, "#cmp-plot")
    means = [t for t in traces if t["meta"] and t["meta"]["kind"] == "mean"]
    bands = [t for t in traces if t["meta"] and t["meta"]["kind"] == "band"]
    lows = [t for t in traces if t["meta"] and t["meta"]["kind"] == "band-low"]
    seeds = [t for t in traces if t["meta"] and t["meta"]["kind"] == "seed"]
    assert len(means) == 1 and len(bands) == 1 and len(lows) == 1 and len(seeds) == 2
    assert bands[0]["fill"] == "tonexty" and bands[0]["meta"]["band"] == "ci"
    mean, hi, lo = means[0]["y"], bands[0]["y"], lows[0]["y"]
    assert len(mean) == len(hi) == len(lo) >= 3
    assert all(lo[i] <= mean[i] + 1e-9 and mean[i] <= hi[i] + 1e-9 for i in range(len(mean)))
    # the means are the API's (no statistics are recomputed in the page)
    with server.client() as api:
        cmp = api.get(
            "/compare",
            params={"runs": f"{ids[0]},{ids[1]}", "metric": "test_success", "band": "ci"},
        ).json()
    # the view asked the API for its default grouping (the fields that differ: none but the seed)
    assert len(cmp["groups"]) == 1 and cmp["groups"][0]["mean"] == pytest.approx(mean)
    assert cmp["groups"][0]["label"] in page.inner_text("#cmp-table")
    screenshot(page, "compare")

    # std band, moving average, seeds off: redrawn from the API
    page.click("[data-seg='band'] button[data-value='std']")
    page.wait_for_function(
        "() => [...document.querySelector('#cmp-plot').data].some((t) => t.meta && t.meta.band === 'std')"
    )
    page.click("[data-seg='smooth'] button[data-value='50']")
    page.wait_for_url(re.compile(r".*smooth=50"))
    page.uncheck("#seeds-toggle")
    page.wait_for_function(
        "() => ![...document.querySelector('#cmp-plot').data].some((t) => t.meta && t.meta.kind === 'seed')"
    )
    # the whole sweep by id
    page.goto(f"/#/compare?sweep={body['sweep']['id']}")
    page.wait_for_function(
        "() => document.querySelector('#cmp-plot') && document.querySelector('#cmp-plot').dataset.drawn"
    )
    assert "Compare 2 runs" in page.inner_text("h1")
    page.goto(f"/#/compare?runs={ids[0]},{ids[1]}&seeds=0")
    page.wait_for_function(
        "() => document.querySelector('#cmp-plot') && document.querySelector('#cmp-plot').dataset.drawn"
    )
    # group by seed: one group per run
    page.click("label.chip:has(input[value='seed'])")
    page.wait_for_function(
        "() => [...document.querySelector('#cmp-plot').data].filter((t) => t.meta && t.meta.kind === 'mean').length === 2"
    )


def test_form_sections_and_relevance_come_from_the_schema(page, server) -> None:
    """Every field sits in the section its schema names; a critic-only field is marked as not
    applying when another critic is picked, with the critics the schema lists, and back."""
    with server.client() as api:
        schema = api.get("/schema").json()
    page.goto("/#/new")
    page.wait_for_selector("#run-form")
    titles = page.eval_on_selector_all(
        "details.group .group-title", "els => els.map((e) => e.textContent)"
    )
    assert titles == [g["title"] for g in schema["x-groups"]]  # no "Other": every field is placed
    for name, prop in schema["properties"].items():
        title = next(g["title"] for g in schema["x-groups"] if g["id"] == prop["x-group"])
        box = page.locator(
            f"details.group:has(.group-title:text-is('{title}')) .field[data-name='{name}']"
        )
        assert box.count() == 1, name
    ens = schema["properties"]["ensemble_size"]["x-critics"]
    drop = schema["properties"]["dropout"]["x-critics"]
    box = {f: page.locator(f".field[data-name='{f}']") for f in ("ensemble_size", "dropout")}
    disabled = "(el) => el.classList.contains('disabled')"
    page.select_option("#f-critic", "mc_dropout")
    assert box["ensemble_size"].evaluate(disabled) and not box["dropout"].evaluate(disabled)
    assert box["ensemble_size"].locator(".relevance").inner_text() == f"(used by {' / '.join(ens)})"
    page.select_option("#f-critic", "ensemble")
    assert not box["ensemble_size"].evaluate(disabled) and box["dropout"].evaluate(disabled)
    assert box["dropout"].locator(".relevance").inner_text() == f"(used by {' / '.join(drop)})"
    assert box["ensemble_size"].locator(".relevance").inner_text() == ""
    # a task-only field follows the task the same way
    height = page.locator(".field[data-name='planar_height']")
    page.select_option("#f-task", "reach")
    assert height.evaluate(disabled)
    page.select_option("#f-task", "reach_2d")
    assert not height.evaluate(disabled)


def test_api_validation_error_shown_next_to_its_field(page, server) -> None:
    page.goto("/#/new")
    page.wait_for_selector("#run-form")
    page.select_option("#f-critic", "mc_dropout")
    page.fill("#f-dropout", "1.5")
    with page.expect_response(
        lambda r: r.url.endswith("/api/runs") and r.request.method == "POST"
    ) as resp:
        page.click("#submit-btn")
    assert resp.value.status == 422
    err = page.locator(".field[data-name='dropout'] .field-error")
    err.wait_for()
    assert "less than 1" in err.inner_text()
    assert (
        page.locator(".field[data-name='dropout']").get_attribute("class").count("has-error") == 1
    )
    assert page.get_attribute("#f-dropout", "aria-invalid") == "true"
    assert "dropout" in page.inner_text("#form-error")
    assert page.url.endswith("#/new")  # nothing was queued; still on the form
    screenshot(page, "form_error")
    # typing clears the message
    page.fill("#f-dropout", "0.2")
    assert err.inner_text() == ""

    # a model-level error (worker/contract/config.py's validator) lands on the field it names
    page.select_option("#f-critic", "nn")
    page.fill("#f-ucb_rho", "1")
    page.click("#submit-btn")
    err = page.locator(".field[data-name='ucb_rho'] .field-error")
    page.wait_for_function(
        "() => document.querySelector(\".field[data-name='ucb_rho'] .field-error\").textContent.length > 0"
    )
    assert "eq. 11" in err.inner_text()

    # a sweep combination error points at the grid input
    page.fill("#f-ucb_rho", "0")
    page.click("button[data-mode='sweep']")
    page.check("input[name='grid-critic'][value='nn']")
    page.check("input[name='grid-goal_selection'][value='argmax']")
    page.click("#submit-btn")
    page.wait_for_function(
        "() => document.querySelector('#ge-goal_selection').textContent.length > 0"
    )
    assert "predictive variance" in page.inner_text("#ge-goal_selection")


def test_live_progress_cancel_retry_delete(page, server) -> None:
    with server.client() as api:
        # a longer run so it is still going while we watch it
        long = api.post(
            "/runs", json={"config": {**TINY, "steps": 20_000}, "tags": ["ui-live"]}
        ).json()["runs"][0]
    rid = long["id"]
    page.goto("/#/runs?tag=ui-live")
    page.wait_for_selector(f"tr[data-id='{rid}']")
    page.evaluate("window.__noReload = true")
    page.wait_for_selector(f"tr[data-id='{rid}'][data-status='running']", timeout=RUN_TIMEOUT_MS)
    # progress moves by SSE, without reloading the page
    page.wait_for_function(
        f"() => Number(document.querySelector(\"tr[data-id='{rid}'] .progress\").getAttribute('aria-valuenow')) > 0 "
        f"|| /ETA/.test(document.querySelector(\"tr[data-id='{rid}'] .eta\").textContent)",
        timeout=RUN_TIMEOUT_MS,
    )
    assert page.evaluate("window.__noReload") is True
    page.wait_for_function(
        f"() => /ETA \\d/.test(document.querySelector(\"tr[data-id='{rid}'] .eta\").textContent)",
        timeout=60_000,
    )
    screenshot(page, "runs_live")

    page.click(f"tr[data-id='{rid}'] button[data-act='cancel']")
    page.wait_for_selector(f"tr[data-id='{rid}'][data-status='cancelled']", timeout=60_000)
    page.click(f"tr[data-id='{rid}'] button[data-act='retry']")
    page.wait_for_selector(
        f"tr[data-id='{rid}'][data-status='queued'], tr[data-id='{rid}'][data-status='running']"
    )
    page.click(f"tr[data-id='{rid}'] button[data-act='cancel']")
    page.wait_for_selector(f"tr[data-id='{rid}'][data-status='cancelled']", timeout=60_000)
    page.once("dialog", lambda d: d.accept())
    page.click(f"tr[data-id='{rid}'] button[data-act='delete']")
    page.wait_for_function(
        f"() => !document.querySelector(\"tr[data-id='{rid}']\") || document.querySelector('.toast-error')",
        timeout=30_000,
    )
    assert not page.locator(".toast-error").count(), page.inner_text(".toast-error")
    page.wait_for_selector(".empty-state")
    assert "No runs match these filters" in page.inner_text(".empty-state")
    with server.client() as api:
        assert api.get(f"/runs/{rid}").status_code == 404


def test_empty_states_and_readable_errors(page, server) -> None:
    page.goto("/#/compare")
    page.wait_for_selector(".empty-state")
    assert "No runs selected" in page.inner_text(".empty-state")
    screenshot(page, "compare_empty")
    page.goto("/#/compare?runs=999999")
    page.wait_for_selector(".error-box")
    assert "not found" in page.inner_text(".error-box").lower()
    page.goto("/#/runs/999999")
    page.wait_for_selector(".empty-state")
    assert "does not exist" in page.inner_text(".empty-state")
    page.goto("/#/nowhere")
    page.wait_for_selector(".empty-state")
    assert "Page not found" in page.inner_text(".empty-state")
    page.goto("/#/runs?tag=no-such-tag")
    page.wait_for_selector(".empty-state")
    assert "No runs match these filters" in page.inner_text(".empty-state")
    # a queued run's detail page explains what happens next
    with server.client() as api:
        run = api.post(
            "/runs", json={"config": {**TINY, "steps": 50}, "tags": ["ui-empty"]}
        ).json()["runs"][0]
    page.goto(f"/#/runs/{run['id']}")
    page.wait_for_selector("#d-title")
    text = page.inner_text("#main")
    assert "Waiting for a worker" in text or "No metrics yet" in text or "Learning curves" in text


def test_parse_detail_maps_locations_to_fields(page, server) -> None:
    page.goto("/#/runs")
    page.wait_for_selector("#runs-body")
    res = page.evaluate(
        """async () => {
             const { parseDetail } = await import('/static/js/api.js');
             const known = new Set(['dropout', 'ucb_rho', 'seed']);
             return [
               parseDetail([{loc: ['body', 'config', 'dropout'], msg: 'Input should be less than 1'}], known),
               parseDetail([{loc: ['body', 'config'], msg: "Value error, ucb_rho: eq. 11 applies ..."}], known),
               parseDetail([{loc: ['body', 'grid', 'seed', 0], msg: 'bad'}], known),
               parseDetail('run 3 is running; cancel it first', known),
             ];
           }"""
    )
    assert res[0]["fieldErrors"] == {"dropout": "Input should be less than 1"}
    assert res[1]["fieldErrors"]["ucb_rho"].startswith("ucb_rho: eq. 11")
    assert res[2]["fieldErrors"]["seed"] == "bad" and res[2]["fieldErrors"]["grid.seed"] == "bad"
    assert res[3]["message"] == "run 3 is running; cancel it first"


def test_obstacle_task_safe_success_obstacle_and_risk_map(page, server) -> None:
    cfg = {**TINY, "task": "reach_obstacle_2d", "eval_every": 1}
    with server.client() as api:
        run = api.post("/runs", json={"config": cfg, "tags": ["ui-obstacle"]}).json()["runs"][0]
    page.goto(f"/#/runs/{run['id']}")
    page.wait_for_selector("#d-title .badge[data-status='succeeded']", timeout=RUN_TIMEOUT_MS)

    # the obstacle is a rectangle on the heatmap and on the risk map
    page.wait_for_function(
        "() => document.querySelector('#heat-1') && document.querySelector('#heat-1').layout"
    )
    shapes = page.evaluate("() => document.querySelector('#heat-1').layout.shapes")
    assert len(shapes) == 1 and shapes[0]["type"] == "rect" and shapes[0]["x1"] > shapes[0]["x0"]
    page.wait_for_selector("#risk-plot")
    assert len(page.evaluate("() => document.querySelector('#risk-plot').layout.shapes")) == 1
    codes = page.evaluate("() => document.querySelector('#risk-plot').data[0].z.flat()")
    assert codes and all(c in range(8) for c in codes)
    # safe success curve next to test success
    page.wait_for_function(
        "() => (document.querySelector('#p-success').data || []).some((t) => t.name === 'safe success')"
    )
    screenshot(page, "run_detail_obstacle")

    # compare: test success with the safe success dashed in the same panel
    page.goto(f"/#/compare?runs={run['id']}")
    page.wait_for_function(
        "() => (document.querySelector('#cmp-plot').data || []).some((t) => t.meta && t.meta.safe)"
    )
    means = [t for t in plot_data(page, "#cmp-plot") if t["meta"] and t["meta"]["kind"] == "mean"]
    assert sorted(m["meta"]["safe"] for m in means) == [False, True]
    assert "safe success" in page.evaluate(
        "() => document.querySelector('#cmp-plot').layout.annotations[0].text"
    )
    screenshot(page, "compare_obstacle")


def test_pure_modules_in_the_browser(page, server) -> None:
    """The small pure helpers the views rely on, run in the page as the views run them."""
    page.goto("/#/runs")
    page.wait_for_selector("#runs-body")
    res = page.evaluate(
        """async () => {
             const u = await import('/static/js/util.js');
             const r = await import('/static/js/riskmap.js');
             const g = await import('/static/js/grids.js');
             const now = Date.parse('2026-01-01T00:10:00Z');
             const run = {status: 'running', env_steps: 250, total_steps: 1000, started_at: '2026-01-01T00:00:00'};
             // grids arrive as JSON rows; null is a NaN cell
             const grid = g.normaliseGrid({episode: 3, shape: [2, 2], extent: [0, 1, 0, 1], values: [[1, 2], [3, 4]], initial_pos: [0.5, 0.5], goal: null, obstacle: null});
             const holed = g.normaliseGrid({episode: 4, shape: [1, 2], extent: [0, 1, 0, 1], values: [[null, 5]]});
             const rm = r.computeRiskMap(grid, [{goal: [0.9, 0.9, 0.4], collisions: 2}, {goal: [0.1, 0.1, 0.4], collisions: 0}, {goal: [1.0, 1.0, 0.4], collisions: 0}]);
             return {
               progress: u.runProgress(run, now), succeeded: u.runProgress({...run, status: 'succeeded'}, now).frac,
               duration: u.fmtDuration(3725), ma: u.movingAverage([0, 1, 1, null, 1], 2),
               grid: {z: grid.z, xs: grid.xs, min: grid.min, max: grid.max},
               holed: {z: holed.z, min: holed.min, max: holed.max},
               risk: {codes: rm.codes, visits: rm.visits, median: rm.median, used: rm.episodesUsed},
               block: r.autoBlock([32, 32], 150), block1: r.autoBlock([8, 8], 1000),
               labels: r.QUADRANTS.map((q) => q.label),
             };
           }"""
    )
    # 250 of 1000 steps in 600 s: 1800 s to go
    assert res["progress"]["frac"] == 0.25 and abs(res["progress"]["eta"] - 1800) < 1e-6
    assert res["succeeded"] == 1 and res["duration"] == "1h 02m"
    assert res["ma"] == [0, 0.5, 1, 1, 1]
    assert res["grid"]["z"] == [[1, 2], [3, 4]] and res["grid"]["xs"] == [0.25, 0.75]
    assert (res["grid"]["min"], res["grid"]["max"]) == (1, 4)
    assert res["holed"] == {"z": [[None, 5]], "min": 5, "max": 5}
    # median 2.5: top row (y high) is high uncertainty; the goal at (0.9, 0.9) collided
    assert res["risk"]["codes"] == [[0, 0], [2, 3]] and res["risk"]["median"] == 2.5
    assert res["risk"]["visits"] == [[1, 0], [0, 2]] and res["risk"]["used"] == 3
    assert res["block"] == 4 and res["block1"] == 1
    assert res["labels"] == [
        "Safe area",
        "Avoided: low reward",
        "Active exploration",
        "Avoided: high uncertainty",
    ]


def test_run_deleted_elsewhere_disappears_live(page, server) -> None:
    with server.client() as api:
        run = api.post(
            "/runs", json={"config": {**TINY, "steps": 50}, "tags": ["ui-deleted"]}
        ).json()["runs"][0]
        api.post(f"/runs/{run['id']}/cancel")
        page.goto("/#/runs?tag=ui-deleted")
        page.wait_for_selector(f"tr[data-id='{run['id']}']")
        page.evaluate("window.__noReload = true")
        # wait until cancelled or finished (a tiny run may finish first), then delete it from "another client"
        page.wait_for_selector(
            f"tr[data-id='{run['id']}']:is([data-status='cancelled'], [data-status='succeeded'])",
            timeout=RUN_TIMEOUT_MS,
        )
        assert api.delete(f"/runs/{run['id']}").status_code == 204
    page.wait_for_selector(f"tr[data-id='{run['id']}']", state="detached")
    assert page.evaluate("window.__noReload") is True
    assert "No runs match these filters" in page.inner_text(".empty-state")


def test_api_token_from_the_settings_box(browser, tmp_path) -> None:
    """With a token on the server every API call but /api/health needs it (reads too): the
    views say so until it is set in Settings; then the form, the live stream and the CSV
    download all work with it."""
    srv = LiveServer(tmp_path, token="ui-secret").start()
    try:
        ctx = browser.new_context(
            viewport={"width": 1440, "height": 900}, base_url=srv.url, accept_downloads=True
        )
        page = ctx.new_page()
        page.set_default_timeout(20_000)
        errors: list[str] = []
        page.on("pageerror", lambda e: errors.append(str(e)))
        try:
            page.goto("/#/new")
            page.wait_for_selector("text=API token in Settings")
            assert page.get_attribute("#live-status", "data-state") != "live"
            page.click("#settings-btn")
            page.fill("#token-input", "ui-secret")
            page.click("#token-save")
            # Saved by the form's submit handler; the assertion waits for it.
            page.wait_for_function("localStorage.getItem('ugarl.token') === 'ui-secret'")
            page.wait_for_selector("#run-form")  # the view reloaded with the token
            page.wait_for_selector("#live-status[data-state='live']")
            page.click("button[data-preset='tiny']")
            with page.expect_response(
                lambda r: r.url.endswith("/api/runs") and r.request.method == "POST"
            ) as resp:
                page.click("#submit-btn")
            assert resp.value.status == 201
            assert resp.value.request.headers["authorization"] == "Bearer ui-secret"
            page.wait_for_url(re.compile(r".*#/runs/\d+$"))
            rid = int(page.url.rsplit("/", 1)[1])
            page.wait_for_selector("#d-title .badge[data-status='queued']")
            # A change made elsewhere arrives over the token-authenticated event stream.
            with srv.client() as api:
                assert api.post(f"/runs/{rid}/cancel").status_code == 200
            page.wait_for_selector("#d-title .badge[data-status='cancelled']")
            with page.expect_download() as download:
                page.click(f"a[download][href='/api/runs/{rid}/metrics.csv']")
            assert download.value.suggested_filename == f"run-{rid}-episodes.csv"
            assert download.value.failure() is None
            assert not errors, errors
        finally:
            ctx.close()
    finally:
        srv.stop()


def test_sweep_form_range_is_the_servers_parse_like_cli_and_api(page, server) -> None:
    """`seed=0:3` is seeds 0, 1, 2 (stop excluded) from the form, the API and `ugarl sweep`:
    the form sends the text, the server parses it, and all three queue the same runs."""
    base = {**TINY, "steps": 50}
    with server.client() as api:
        by_api = api.post("/sweeps/preview", json={"base": base, "grid": {"seed": "0:3"}}).json()
    assert by_api["count"] == 3 and by_api["grid"]["seed"] == [0, 1, 2]

    page.goto("/#/new")
    page.wait_for_selector("#run-form")
    page.click("button[data-mode='sweep']")
    page.click("button[data-preset='tiny']")
    page.fill("#f-steps", "50")
    page.fill("#run-tags", "ui-range")
    # a range the server cannot parse: its 422 message next to the grid input, no count
    page.fill("#g-seed", "0:x")
    page.wait_for_function("() => document.querySelector('#ge-seed').textContent.length > 0")
    assert page.inner_text("#sweep-count") == "–"
    page.fill("#g-seed", "0:3")
    page.wait_for_function(
        "() => /server: 3 valid/.test(document.querySelector('#sweep-server').textContent)"
    )
    assert page.inner_text("#sweep-count") == "3" and page.inner_text("#ge-seed") == ""
    with page.expect_request(lambda r: r.url.endswith("/api/sweeps") and r.method == "POST") as req:
        page.click("#submit-btn")
    assert req.value.post_data_json["grid"] == {"seed": "0:3"}  # the text, not a parsed list
    resp = req.value.response()
    assert resp.status == 201, resp.text()
    by_form = resp.json()

    args = [
        "--api",
        server.url,
        "--base",
        json.dumps(base),
        "--grid",
        "seed=0:3",
        "--tag",
        "cli-range",
    ]
    cli = subprocess.run(
        [*ugarl_command(), "sweep", *args],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert cli.returncode == 0, cli.stderr
    with server.client() as api:
        sweeps = api.get("/sweeps").json()["sweeps"]
        by_cli = api.get(f"/sweeps/{max(s['id'] for s in sweeps)}").json()
        for sw in (by_form["sweep"]["id"], by_cli["id"]):
            api.post(f"/sweeps/{sw}/cancel")  # the runs themselves are not the point

    def seeds_and_names(runs: list[dict]) -> list[tuple[int, str]]:
        return sorted((r["config"]["seed"], r["name"]) for r in runs)

    expected = sorted(zip([0, 1, 2], sorted(by_api["names"]), strict=True))
    assert seeds_and_names(by_form["runs"]) == expected
    assert seeds_and_names(by_cli["runs"]) == expected
    assert by_form["sweep"]["grid"]["seed"] == by_cli["grid"]["seed"] == [0, 1, 2]


def test_api_values_are_shown_as_text_never_as_markup(page, server) -> None:
    """Names, tags and sweep names are user input: every view shows them escaped."""
    evil = '<img src=x onerror="window.__xss = 1">'
    cfg = {**TINY, "steps": 50}
    with server.client() as api:
        sweep = api.post(
            "/sweeps",
            json={"base": cfg, "grid": {"seed": "0:1"}, "name": f"sw {evil}", "tags": [evil]},
        ).json()
        sid = sweep["sweep"]["id"]
        rid = sweep["runs"][0]["id"]
        api.post(f"/sweeps/{sid}/cancel")
        api.post("/runs", json={"config": cfg, "name": f"run {evil}", "tags": ["ui-xss"]})
    checks = [
        (f"/#/runs?sweep={sid}", "#sweep-banner h2"),
        ("/#/runs?tag=ui-xss", ".runs-table tbody tr"),
        (f"/#/runs/{rid}", "#d-meta .tag"),
        (f"/#/compare?sweep={sid}", "h1"),
    ]
    for url, selector in checks:
        page.goto(url)
        page.wait_for_selector(selector)
        assert evil in page.inner_text("#main"), url
        assert page.locator("#main img").count() == 0, url
    assert page.evaluate("window.__xss") is None


def test_retry_from_the_checkpoint_or_from_scratch(page, server) -> None:
    """A cancelled run with a checkpoint offers both retries; scratch deletes its rows first."""
    cfg = {**TINY, "steps": 20_000, "checkpoint_every": 2}
    with server.client() as api:
        rid = api.post("/runs", json={"config": cfg, "tags": ["ui-retry"]}).json()["runs"][0]["id"]
        for _ in range(600):  # until the worker stored a checkpoint (a few seconds)
            if api.get(f"/runs/{rid}").json()["checkpoint_episode"]:
                break
            page.wait_for_timeout(200)
        assert api.post(f"/runs/{rid}/cancel").status_code == 200
    page.goto(f"/#/runs/{rid}")
    page.wait_for_selector("#d-title .badge[data-status='cancelled']", timeout=RUN_TIMEOUT_MS)
    with server.client() as api:
        at = api.get(f"/runs/{rid}").json()["checkpoint_episode"]
    assert page.inner_text("#d-actions button[data-act='retry']") == f"Retry from episode {at}"
    page.once("dialog", lambda d: d.accept())  # "Delete the metrics and checkpoint ...?"
    with page.expect_response(f"**/api/runs/{rid}/retry") as got:
        page.click("#d-actions button[data-act='retry-scratch']")
    run = got.value.json()
    assert (run["status"], run["episodes"], run["checkpoint_episode"]) == ("queued", 0, None)
    assert json.loads(got.value.request.post_data) == {"from": "scratch"}
    assert not page.locator(".toast-error").count()
    with server.client() as api:
        api.post(f"/runs/{rid}/cancel")


def test_continue_a_finished_run_to_a_larger_budget(page, server) -> None:
    """Continue… asks for the budget, opens the new run, which trains on from the old one's end."""
    with server.client() as api:
        made = api.post("/runs", json={"config": TINY, "tags": ["ui-continue"]}).json()
    rid = made["runs"][0]["id"]
    page.goto(f"/#/runs/{rid}")
    page.wait_for_selector("#d-title .badge[data-status='succeeded']", timeout=RUN_TIMEOUT_MS)
    page.once("dialog", lambda d: d.accept("600"))
    with page.expect_response(f"**/api/runs/{rid}/continue") as got:
        page.click("#d-actions button[data-act='continue']")
    new = got.value.json()
    assert json.loads(got.value.request.post_data) == {"steps": 600}
    assert new["continued_from"] == rid and new["env_steps"] == TINY["steps"]
    page.wait_for_function(f"location.hash === '#/runs/{new['id']}'")
    page.wait_for_selector("#d-title .badge[data-status='succeeded']", timeout=RUN_TIMEOUT_MS)
    assert f"continues #{rid}" in page.inner_text("#d-meta")
    assert "600 / 600 env steps" in page.inner_text("#d-progress").replace(",", "")
    assert not page.locator(".toast-error").count()
    page.click(f"#d-meta a[href='#/runs/{rid}']")
    page.wait_for_function(f"location.hash === '#/runs/{rid}'")
    assert "300 / 300 env steps" in page.inner_text("#d-progress").replace(",", "")
