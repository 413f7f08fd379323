// Run detail (#/runs/{id}): header + actions, learning curves (live, incremental
// via metrics?since=), the 2-D uncertainty heatmap with an episode slider
// (paper Fig. 3a / 5a), a second run side by side, and Table II as a map.
// Components share one store; this file loads the run and keeps it live.
import { api, errorMessage, getSchema } from "../../api.js";
import { isActive, isObstacleTask } from "../../contract.js";
import { forgetGrids } from "../../grids.js";
import { html } from "../../html.js";
import { eventsState, onRun, onRunDeleted } from "../../sse.js";
import { createStore } from "../../store.js";
import { emptyState, errorBox, plotlyReady, throttle } from "../../util.js";
import { curvesHtml, drawCurves } from "./curves.js";
import { mountActions, renderDeleted, renderHeader } from "./header.js";
import { mountHeatmap } from "./heatmap.js";
import { fillOtherPicker } from "./other-run.js";
import { mountRisk } from "./risk.js";
import { renderConfig, renderStats } from "./summary.js";

const section = (id, title, extra = "") =>
  html`<div class="section-title"><h2 id="${id}">${title}</h2>${extra}</div>`;

function shellHtml(runId, obstacle) {
  const fig = html` <span class="muted small">(paper Fig. 3a / 5a)</span>`;
  const picker = html`<label class="ctl small">Side by side with <select id="other-run"
    aria-label="Second run to show side by side"><option value="">— another run —</option></select></label>`;
  return html`<div class="detail-head">
      <div>
        <div class="muted small"><a href="#/runs">Runs</a> / #${runId}</div>
        <h1 id="d-title"></h1>
        <div class="meta" id="d-meta"></div>
        <div class="detail-progress" id="d-progress"></div>
      </div>
      <div class="page-actions" id="d-actions"></div>
    </div>
    <div id="d-error"></div>
    <div class="stats" id="d-stats"></div>
    <section aria-labelledby="h-curves">
      ${section("h-curves", "Learning curves", html`<span class="muted small" id="curves-note"></span>`)}
      <div id="curves-empty"></div>
      <div class="plot-grid" id="curves">${curvesHtml(obstacle)}</div>
    </section>
    <section aria-labelledby="h-heat" style="margin-top:22px">
      ${section("h-heat", html`Uncertainty heatmap${fig}`, picker)}
      <div id="heat-body"><p class="loading">Loading grids…</p></div>
    </section>
    <section aria-labelledby="h-risk" style="margin-top:22px">
      ${section("h-risk", html`Uncertainty × risk map <span class="muted small">(paper Table II)</span>`)}
      <div id="risk-body"></div>
    </section>
    <section aria-labelledby="h-config" style="margin-top:22px">
      ${section(
        "h-config",
        "Config",
        html`<span class="muted small">values that differ from the defaults
        are highlighted</span>`,
      )}
      <div class="card card-pad"><div class="config-cols" id="d-config"></div></div>
    </section>`;
}

function missingHtml(runId, err) {
  const head = html`<div class="page-head"><div><h1>Run #${runId}</h1></div>
    <div class="page-actions"><a class="btn" href="#/runs">← Runs</a></div></div>`;
  const body =
    err.status === 404
      ? emptyState(
          `Run #${runId} does not exist`,
          html`<p>It may have been deleted. Go back to the <a href="#/runs">runs</a>
            or <a href="#/new">launch a new one</a>.</p>`.text,
        )
      : errorBox(errorMessage(err), `<a href="#/runs">Back to the runs</a>`);
  return head.text + body;
}

const emptyMetrics = () => ({ episodes: new Map(), evals: new Map(), nextSince: 0 });

function initialState(run) {
  return {
    run,
    ...emptyMetrics(),
    grids: null, // GridSet of this run
    other: null, // GridSet of the comparison run
    otherId: null,
    otherRun: null,
    frame: 0,
    playing: null,
    follow: true,
    defaults: {},
    riskThreshold: 0,
    riskBlock: 0, // 0 = auto
  };
}

/** Episodes and evaluations after the last one held (`metrics?since=`); how many are new. */
async function fetchMetrics(store) {
  const { run, episodes, evals, nextSince } = store.get();
  const data = await api(`/api/runs/${run.id}/metrics`, { query: { since: nextSince } });
  let added = 0;
  let next = nextSince;
  for (const r of data?.episodes || []) {
    if (!episodes.has(r.episode)) added++;
    episodes.set(r.episode, r);
    next = Math.max(next, r.episode + 1);
  }
  for (const r of data?.evaluations || []) {
    if (!evals.has(r.epoch)) added++;
    evals.set(r.epoch, r);
  }
  store.set({ nextSince: next });
  return added;
}

/**
 * Keep the page live: SSE run events (header, refetch of metrics and grids), deletion
 * elsewhere, and a poll while the run is active and SSE is down. Returns the disposers.
 */
function mountLive(v) {
  const { $, store, runId, heat, risk } = v;
  let busy = false;
  let again = false;
  async function refresh() {
    if (v.disposed) return;
    if (busy) {
      again = true; // run once more when the current refresh ends
      return;
    }
    busy = true;
    again = false;
    try {
      const added = await fetchMetrics(store);
      if (added) v.drawMetrics();
      await heat.refresh();
      if (added) risk.draw();
    } catch (err) {
      if (!v.disposed) $("#curves-note").textContent = `live update failed: ${errorMessage(err)}`;
    } finally {
      busy = false;
      if (again && !v.disposed) refreshSoon();
    }
  }
  const refreshSoon = throttle(refresh, 1500);
  const offRun = onRun((r) => {
    if (r.id !== runId) return;
    const prev = store.get("run");
    store.set({ run: { ...prev, ...r } });
    if (r.status === "queued" && prev.status !== "queued") {
      // retried: rows after the checkpoint are rewritten, so start from scratch
      store.set(emptyMetrics());
      forgetGrids(runId);
      heat.init();
    }
    const moved = r.episodes !== prev.episodes || r.env_steps !== prev.env_steps;
    if (moved || r.status !== prev.status) refreshSoon();
  });
  const offDeleted = onRunDeleted((id) => {
    if (id !== runId) return;
    store.set({ run: { ...store.get("run"), status: "deleted" } });
    renderDeleted($);
  });
  const poll = setInterval(async () => {
    const current = store.get("run");
    if (!isActive(current.status)) return;
    if (eventsState() === "live") {
      renderHeader($, current); // tick the duration / ETA
      return;
    }
    try {
      store.set({ run: { ...store.get("run"), ...(await api(`/api/runs/${runId}`)) } });
    } catch {
      // keep the last known run
    }
    refresh();
  }, 3000);
  return [refreshSoon.cancel, offRun, offDeleted, () => clearInterval(poll)];
}

/** Header, config (defaults from the schema), heatmap, risk map: components on the store. */
function mountParts(v) {
  const { $, store } = v;
  store.subscribe("run", (st) => renderHeader($, st.run));
  store.subscribe("defaults", (st) => renderConfig($("#d-config"), st));
  getSchema()
    .then((sch) => {
      const defaults = {};
      for (const [k, p] of Object.entries(sch.properties || {})) defaults[k] = p.default;
      store.set({ defaults });
    })
    .catch(() => {});
  mountActions($, store, { onRetried: () => store.set(emptyMetrics()) });
  v.heat = mountHeatmap($, store);
  v.risk = mountRisk($, store);
  $("#other-run").addEventListener("change", (e) =>
    v.heat.pickOther(Number(e.target.value) || null),
  );
  v.drawMetrics = () => {
    drawCurves($, store.get(), v.obstacle);
    renderStats($("#d-stats"), store.get());
  };
}

export async function mount(el, ctx) {
  const runId = Number(ctx.params.id);
  el.innerHTML = `<p class="loading">Loading run #${runId}…</p>`;
  let run;
  try {
    run = await api(`/api/runs/${runId}`);
  } catch (err) {
    if (ctx.isCurrent()) el.innerHTML = missingHtml(runId, err);
    return () => {};
  }
  if (!ctx.isCurrent()) return () => {}; // navigated away while loading
  const store = createStore(initialState(run));
  const obstacle = isObstacleTask(run.config?.task);
  el.innerHTML = shellHtml(runId, obstacle).text;
  const shell = [...el.children]; // this view's nodes (the next view may own `el` at dispose)
  const $ = (sel) => el.querySelector(sel);
  const v = { $, store, runId, obstacle, disposed: false };
  mountParts(v);
  const disposers = [v.heat.stopPlay, ...mountLive(v)];
  const dispose = () => {
    v.disposed = true;
    for (const d of disposers) {
      try {
        d();
      } catch {
        // keep disposing the rest
      }
    }
    if (!plotlyReady()) return;
    for (const node of shell)
      for (const d of node.querySelectorAll(".js-plotly-plot")) Plotly.purge(d);
  };

  // first paint
  renderHeader($, run);
  renderConfig($("#d-config"), store.get());
  try {
    await fetchMetrics(store);
  } catch (err) {
    $("#curves-empty").innerHTML = errorBox(errorMessage(err));
  }
  // Navigated away while loading: the router disposes; draw nothing into the next view.
  if (!ctx.isCurrent()) return dispose;
  v.drawMetrics();
  await v.heat.init();
  if (!ctx.isCurrent()) return dispose;
  v.risk.draw();
  fillOtherPicker($("#other-run"), run);
  const onResize = () => {
    for (const d of el.querySelectorAll(".js-plotly-plot")) Plotly.Plots.resize(d);
  };
  window.addEventListener("resize", onResize);
  disposers.push(() => window.removeEventListener("resize", onResize));

  return dispose;
}
