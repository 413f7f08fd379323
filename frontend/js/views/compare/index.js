// Compare (#/compare?runs=1,2,3): learning curves aggregated by the API
// (GET /api/compare): group mean with a std or 95% CI band, optional trailing
// moving average (smooth=50, paper Fig. 4), faint per-seed lines, one panel
// per task. Seed statistics come from the server; nothing is recomputed here.
// Components: controls.js, plot.js (traces), tables.js, pick.js (no runs yet).
import { api, errorMessage } from "../../api.js";
import { isActive, isObstacleTask } from "../../contract.js";
import { html } from "../../html.js";
import { onRun } from "../../sse.js";
import { createStore } from "../../store.js";
import { emptyState, errorBox, PLOT_CONFIG, plotlyReady, throttle } from "../../util.js";
import { controlsHtml, defaultGroupBy, mountControls, renderGroupBy } from "./controls.js";
import { mountPicker } from "./pick.js";
import { buildLayout, buildTraces, METRICS, taskOf } from "./plot.js";
import { groupsTableHtml, runsTableHtml } from "./tables.js";

function parseIds(s) {
  const ids = String(s || "")
    .split(/[,\s]+/)
    .map((x) => Number(x));
  return [...new Set(ids.filter((x) => Number.isInteger(x) && x > 0))];
}

function initialState(q) {
  const band = q.get("band");
  return {
    metric: METRICS.some((m) => m.value === q.get("metric")) ? q.get("metric") : "test_success",
    groupBy: q.get("group_by") !== null ? q.get("group_by").split(",").filter(Boolean) : null,
    band: ["ci", "std", "none"].includes(band) ? band : "ci",
    smooth: q.get("smooth") === "50" ? 50 : 0,
    seeds: q.get("seeds") !== "0",
    runs: new Map(),
    data: null,
    safe: null,
  };
}

function shellHtml(ids, sweepName, state) {
  const sweep = sweepName ? html` <span class="muted">· ${sweepName}</span>` : "";
  return html`<div class="page-head">
      <div><h1>Compare ${ids.length} run${ids.length === 1 ? "" : "s"}${sweep}</h1>
        <p class="muted" id="cmp-sub">Mean across seeds with a band, aligned on env steps by the API.</p></div>
      <div class="page-actions"><a class="btn" href="#/runs">← Runs</a>
        <a class="btn" id="cmp-rerun" href="#/rerun?runs=${ids.slice(0, 2).join(",")}"
          title="The first two runs' recordings side by side">Open in Rerun</a></div>
    </div>
    ${controlsHtml(state)}
    <div class="card plot-card"><div id="cmp-plot" class="plot" style="height:460px" role="img"
      aria-label="Learning curves"></div>
      <div id="cmp-msg"></div></div>
    <div class="card card-pad" style="margin-top:14px"><div class="section-title"><h2>Groups</h2>
      <span class="muted small">last point of each group's curve</span></div><div id="cmp-table"></div></div>
    <div class="card card-pad" style="margin-top:14px"><div class="section-title"><h2>Runs</h2></div>
      <div id="cmp-runs" class="muted">Loading…</div></div>`;
}

/** Run ids from ?runs=, or every run of ?sweep= (short URLs for big sweeps). */
async function resolveIds(q) {
  const ids = parseIds(q.get("runs"));
  const sweepId = q.get("sweep");
  if (ids.length || !sweepId) return { ids, sweepName: "" };
  const sw = await api(`/api/sweeps/${encodeURIComponent(sweepId)}`);
  return {
    ids: (sw.runs || []).map((r) => r.id),
    sweepName: `sweep #${sw.id}${sw.name ? ` ${sw.name}` : ""}`,
  };
}

export async function mount(el, ctx) {
  const q = ctx.query;
  let ids;
  let sweepName;
  try {
    ({ ids, sweepName } = await resolveIds(q));
  } catch (err) {
    const hint = `Pick runs on the <a href="#/runs">Runs</a> page.`;
    el.innerHTML = `<div class="page-head"><div><h1>Compare</h1></div></div>${errorBox(errorMessage(err), hint)}`;
    return () => {};
  }
  if (!ids.length) {
    mountPicker(el);
    return () => {};
  }
  const store = createStore(initialState(q));
  el.innerHTML = shellHtml(ids, sweepName, store.get()).text;
  const $ = (sel) => el.querySelector(sel);
  const plotEl = $("#cmp-plot");
  let unmounted = false;
  const view = {
    el,
    store,
    ids,
    plotEl,
    msgEl: $("#cmp-msg"),
    tableEl: $("#cmp-table"),
    // Also once the user navigated away while this view was loading: `el` is the next view's.
    get disposed() {
      return unmounted || !ctx.isCurrent();
    },
    set disposed(value) {
      unmounted = value;
    },
  };
  view.syncQuery = () => syncQuery(ctx, q, view);
  view.load = () => load(view);
  view.draw = () => draw(view);
  mountControls(el, store, {
    reload: view.load,
    redraw: () => {
      view.syncQuery();
      if (store.get("data")) view.draw();
    },
  });

  // first load: the runs (table, chips) and the curves in parallel
  const runsLoaded = loadRuns(ids, store).then(
    () => null,
    (err) => err,
  );
  await view.load();
  const runsErr = await runsLoaded;
  if (view.disposed) return () => {};
  if (runsErr) {
    showRunsError(view, runsErr);
    return () => {
      view.disposed = true;
    };
  }
  if (store.get("groupBy") === null) store.set({ groupBy: defaultGroupBy(store.get("runs")) });
  renderGroupBy($("#groupby"), store);
  renderRuns(view);
  // the empty-state hint depends on the runs' status; curves themselves do not
  const data = store.get("data");
  if (data && !(data.groups || []).some((g) => (g.env_steps || []).length)) view.draw();
  return live(view);
}

function syncQuery(ctx, q, { store, ids }) {
  const st = store.get();
  const qs = new URLSearchParams();
  if (q.get("sweep") && !q.get("runs")) qs.set("sweep", q.get("sweep"));
  else qs.set("runs", ids.join(","));
  if (st.metric !== "test_success") qs.set("metric", st.metric);
  if (st.groupBy) qs.set("group_by", st.groupBy.join(","));
  if (st.band !== "ci") qs.set("band", st.band);
  if (st.smooth) qs.set("smooth", String(st.smooth));
  if (!st.seeds) qs.set("seeds", "0");
  ctx.replaceQuery(qs);
}

async function loadRuns(ids, store) {
  const results = await Promise.allSettled(ids.map((id) => api(`/api/runs/${id}`)));
  const runs = new Map();
  results.forEach((r, i) => {
    if (r.status === "fulfilled" && r.value) runs.set(ids[i], r.value);
  });
  store.set({ runs });
  const missing = results.filter((r) => r.status === "rejected");
  if (missing.length === ids.length) throw missing[0].reason;
}

function renderRuns({ el, ids, store }) {
  const runsEl = el.querySelector("#cmp-runs");
  runsEl.classList.remove("muted");
  runsEl.innerHTML = runsTableHtml(ids, store.get("runs")).text;
}

function hidePlot({ plotEl }) {
  if (plotlyReady()) Plotly.purge(plotEl);
  plotEl.style.display = "none";
}

function showRunsError(view, err) {
  view.el.querySelector("#cmp-controls").hidden = true;
  hidePlot(view);
  const hint = html`None of the runs ${view.ids.join(", ")} could be loaded.
    Pick runs on the <a href="#/runs">Runs</a> page.`;
  view.msgEl.innerHTML = errorBox(errorMessage(err), hint.text);
  view.el.querySelector("#cmp-runs").textContent = "";
  view.tableEl.innerHTML = "";
}

const aborts = new WeakMap(); // view -> AbortController of its compare request

function fetchCompare({ store, ids }, metric, signal) {
  const st = store.get();
  // group_by omitted: the API groups by the fields that differ; "," = one group of all runs
  const groupBy = st.groupBy === null ? undefined : st.groupBy.length ? st.groupBy.join(",") : ",";
  const band = st.band === "none" ? "ci" : st.band;
  const query = { runs: ids.join(","), metric, group_by: groupBy, smooth: st.smooth, band };
  return api("/api/compare", { query, signal });
}

async function load(view) {
  const { store } = view;
  aborts.get(view)?.abort();
  const abort = new AbortController();
  aborts.set(view, abort);
  view.syncQuery();
  view.msgEl.innerHTML = "";
  try {
    const data = await fetchCompare(view, store.get("metric"), abort.signal);
    if (view.disposed) return;
    if (store.get("groupBy") === null) {
      store.set({ groupBy: Array.isArray(data?.group_by) ? data.group_by : [] });
      view.syncQuery();
      if (store.get("runs").size) renderGroupBy(view.el.querySelector("#groupby"), store);
    }
    store.set({ data, safe: null });
    view.draw();
    // obstacle tasks: safe success drawn dashed in the same panels
    const obstacle = (data?.groups || []).some((g) => isObstacleTask(taskOf(g)));
    if (store.get("metric") === "test_success" && obstacle) {
      const safe = await fetchCompare(view, "safe_success", abort.signal).catch(() => null);
      if (view.disposed || store.get("data") !== data) return;
      store.set({ safe });
      view.draw();
    }
  } catch (err) {
    if (err.name === "AbortError" || view.disposed) return;
    hidePlot(view);
    view.msgEl.innerHTML = errorBox(
      errorMessage(err),
      `Check the run ids, or pick runs on the <a href="#/runs">Runs</a> page.`,
    );
    view.tableEl.innerHTML = "";
  }
}

function noDataHtml(st) {
  const anyActive = [...st.runs.values()].some((r) => isActive(r.status));
  const why = anyActive
    ? html`The runs are still going: curves appear after the first evaluation epoch (every <code>eval_every</code>
      episodes) and update live.`
    : html`None of these runs recorded <code>${st.metric}</code>. Evaluation metrics need at least one evaluation
      epoch; <code>safe_success</code> exists only on obstacle tasks.`;
  return emptyState("No data for this metric yet", html`<p>${why}</p>`.text);
}

function draw(view) {
  const { store, plotEl, msgEl, tableEl, ids } = view;
  const st = store.get();
  const groups = (st.data?.groups || []).filter((g) => (g.env_steps || []).length);
  const safeGroups = (st.safe?.groups || []).filter(
    (g) => (g.env_steps || []).length && isObstacleTask(taskOf(g)),
  );
  if (!groups.length) {
    hidePlot(view);
    msgEl.innerHTML = noDataHtml(st);
    tableEl.innerHTML = "";
    return;
  }
  if (!plotlyReady()) {
    msgEl.innerHTML = errorBox("Plotly did not load (/static/plotly.min.js).");
    return;
  }
  plotEl.style.display = "";
  msgEl.innerHTML = "";
  const { traces, tasks, colors } = buildTraces(groups, safeGroups, st);
  const revision = `${ids.join(",")}|${st.metric}`;
  const layout = buildLayout(tasks, { ...st, safeShown: safeGroups.length > 0, revision });
  plotEl.style.height = tasks.length > 3 ? "400px" : "460px";
  Plotly.react(plotEl, traces, layout, PLOT_CONFIG);
  // a draw counter and the trace count: what tests and bench/bench_ui.py wait for
  plotEl.dataset.drawn = String(Number(plotEl.dataset.drawn || 0) + 1);
  plotEl.dataset.traces = String(traces.length);
  tableEl.innerHTML = groupsTableHtml(groups, { metric: st.metric, band: st.band, colors }).text;
}

/** Refetch (throttled) while any of the runs changes; resize with the window. */
function live(view) {
  const { store, plotEl } = view;
  const refetch = throttle(() => {
    if (!view.disposed) view.load();
  }, 3000);
  const off = onRun((run) => {
    const runs = store.get("runs");
    if (!runs.has(run.id)) return;
    const prev = runs.get(run.id);
    runs.set(run.id, { ...prev, ...run });
    const changed =
      prev.status !== run.status ||
      prev.latest_test_success !== run.latest_test_success ||
      prev.episodes !== run.episodes;
    if (!changed) return;
    renderRuns(view);
    refetch();
  });
  const onResize = () => {
    if (plotlyReady() && plotEl.data) Plotly.Plots.resize(plotEl);
  };
  window.addEventListener("resize", onResize);
  return () => {
    view.disposed = true;
    off();
    refetch.cancel();
    window.removeEventListener("resize", onResize);
    aborts.get(view)?.abort();
    if (plotlyReady()) Plotly.purge(plotEl);
  };
}
