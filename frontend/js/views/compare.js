// Compare (#/compare?runs=1,2,3): learning curves aggregated by the API
// (GET /api/compare): group mean with a std or 95% CI band, optional trailing
// moving average (smooth=50, paper Fig. 4), faint per-seed lines, one panel
// per task. Seed statistics come from the server; nothing is recomputed here.
import { api, errorMessage } from "../api.js";
import { onRun } from "../sse.js";
import { esc, fmtNum, fmtPct, errorBox, emptyState, PALETTE, hexToRgba, PLOT_CONFIG, throttle, CONFIG_GROUP_FIELDS, OBSTACLE_TASKS, statusBadge, plotlyReady } from "../util.js";

export const timings = { lastDrawMs: null, lastFetchMs: null, traces: 0, points: 0 };

const METRICS = [
  { value: "test_success", label: "Test success", rate: true },
  { value: "safe_success", label: "Safe success (obstacle tasks)", rate: true },
  { value: "test_return", label: "Test return" },
  { value: "success", label: "Train success (episodes)", rate: true },
  { value: "return", label: "Train return" },
  { value: "critic_loss", label: "Critic loss" },
  { value: "actor_loss", label: "Actor loss" },
  { value: "q_mean", label: "Mean Q" },
  { value: "sigma_mean", label: "Mean σ" },
  { value: "collisions", label: "Collisions per episode" },
];
const RATE = new Set(METRICS.filter((m) => m.rate).map((m) => m.value));

function parseIds(s) {
  return [...new Set(String(s || "").split(/[,\s]+/).map((x) => Number(x)).filter((x) => Number.isInteger(x) && x > 0))];
}

function seg(name, items, value) {
  return `<div class="seg" role="group" aria-label="${esc(name)}" data-seg="${esc(name)}">${items.map(([v, l]) => `<button type="button" data-value="${esc(v)}" aria-pressed="${String(v) === String(value)}">${esc(l)}</button>`).join("")}</div>`;
}

export async function mount(el, ctx) {
  const q = ctx.query;
  let ids = parseIds(q.get("runs"));
  const sweepId = q.get("sweep");
  let sweepName = "";
  if (!ids.length && sweepId) {
    // #/compare?sweep=N: every run of the sweep (short URLs for big sweeps)
    try {
      const sw = await api(`/api/sweeps/${encodeURIComponent(sweepId)}`);
      ids = (sw.runs || []).map((r) => r.id);
      sweepName = `sweep #${sw.id}${sw.name ? ` ${sw.name}` : ""}`;
    } catch (err) {
      el.innerHTML = `<div class="page-head"><div><h1>Compare</h1></div></div>${errorBox(errorMessage(err), `Pick runs on the <a href="#/runs">Runs</a> page.`)}`;
      return () => {};
    }
  }
  if (!ids.length) {
    el.innerHTML = `<div class="page-head"><div><h1>Compare</h1><p class="muted">Learning curves of several runs, grouped by any config field.</p></div></div>
      ${emptyState("No runs selected", `<p>Tick runs on the <a href="#/runs">Runs</a> page and press <strong>Compare</strong>, or type run ids here:</p>
      <form id="ids-form" class="inline-form"><label class="sr-only" for="ids-input">Run ids</label><input id="ids-input" placeholder="e.g. 1-4, 9" size="18"> <button class="btn btn-primary" type="submit">Compare</button></form>
      <div id="recent-sweeps"></div>
      <p class="muted small">Tip: filter the Runs page by a sweep and press <em>Compare all</em> in its banner (paper Fig. 4 for a dropout sweep).</p>`)}`;
    api("/api/sweeps").then((data) => {
      const list = (data?.sweeps || []).slice(0, 6);
      if (!list.length) return;
      el.querySelector("#recent-sweeps").innerHTML = `<p>Or compare a recent sweep: ${list.map((sw) => `<a class="btn btn-sm" href="#/compare?sweep=${sw.id}">#${sw.id}${sw.name ? ` ${esc(sw.name)}` : ""} <span class="muted">(${sw.total ?? "?"} runs)</span></a>`).join(" ")}</p>`;
    }).catch(() => { /* the id box still works */ });
    el.querySelector("#ids-form").addEventListener("submit", (e) => {
      e.preventDefault();
      const v = el.querySelector("#ids-input").value;
      const list = [];
      for (const part of v.split(/[,\s]+/).filter(Boolean)) {
        const m = /^(\d+)-(\d+)$/.exec(part);
        if (m) for (let i = +m[1]; i <= +m[2] && list.length < 500; i++) list.push(i); else if (/^\d+$/.test(part)) list.push(+part);
      }
      if (list.length) location.hash = `#/compare?runs=${list.join(",")}`;
    });
    return () => {};
  }

  const state = {
    metric: METRICS.some((m) => m.value === q.get("metric")) ? q.get("metric") : "test_success",
    groupBy: q.get("group_by") !== null ? q.get("group_by").split(",").filter(Boolean) : null,
    band: ["ci", "std", "none"].includes(q.get("band")) ? q.get("band") : "ci",
    smooth: q.get("smooth") === "50" ? 50 : 0,
    seeds: q.get("seeds") !== "0",
    runs: new Map(),
    data: null,
    safe: null,
  };

  el.innerHTML = `
  <div class="page-head">
    <div><h1>Compare ${ids.length} run${ids.length === 1 ? "" : "s"}${sweepName ? ` <span class="muted">· ${esc(sweepName)}</span>` : ""}</h1><p class="muted" id="cmp-sub">Mean across seeds with a band, aligned on env steps by the API.</p></div>
    <div class="page-actions"><a class="btn" href="#/runs">← Runs</a></div>
  </div>
  <div class="card controls" id="cmp-controls">
    <label class="ctl"><span>Metric</span><select id="metric">${METRICS.map((m) => `<option value="${m.value}"${m.value === state.metric ? " selected" : ""}>${esc(m.label)}</option>`).join("")}</select></label>
    <div class="ctl"><span>Band</span>${seg("band", [["ci", "95% CI"], ["std", "± std"], ["none", "none"]], state.band)}</div>
    <div class="ctl"><span>Smoothing</span>${seg("smooth", [[0, "raw"], [50, "MA 50"]], state.smooth)}</div>
    <label class="ctl"><input type="checkbox" id="seeds-toggle"${state.seeds ? " checked" : ""}> individual seeds</label>
    <div class="ctl" style="flex-basis:100%"><span>Group by</span><div class="groupby" id="groupby"></div></div>
  </div>
  <div class="card plot-card"><div id="cmp-plot" class="plot" style="height:460px" role="img" aria-label="Learning curves"></div><div id="cmp-msg"></div></div>
  <div class="card card-pad" style="margin-top:14px"><div class="section-title"><h2>Groups</h2><span class="muted small">last point of each group's curve</span></div><div id="cmp-table"></div></div>
  <div class="card card-pad" style="margin-top:14px"><div class="section-title"><h2>Runs</h2></div><div id="cmp-runs" class="muted">Loading…</div></div>`;

  const plotEl = el.querySelector("#cmp-plot");
  const msgEl = el.querySelector("#cmp-msg");
  const tableEl = el.querySelector("#cmp-table");
  const runsEl = el.querySelector("#cmp-runs");
  const groupEl = el.querySelector("#groupby");
  let abort = null;
  let disposed = false;

  function syncQuery() {
    const qs = new URLSearchParams();
    if (sweepId && !q.get("runs")) qs.set("sweep", sweepId); else qs.set("runs", ids.join(","));
    if (state.metric !== "test_success") qs.set("metric", state.metric);
    if (state.groupBy) qs.set("group_by", state.groupBy.join(","));
    if (state.band !== "ci") qs.set("band", state.band);
    if (state.smooth) qs.set("smooth", String(state.smooth));
    if (!state.seeds) qs.set("seeds", "0");
    ctx.replaceQuery(qs);
  }

  function varyingFields() {
    const out = [];
    const cfgs = [...state.runs.values()].map((r) => r.config || {});
    if (cfgs.length < 2) return out;
    for (const f of CONFIG_GROUP_FIELDS) {
      const vals = new Set(cfgs.map((c) => JSON.stringify(c[f])));
      if (vals.size > 1) out.push(f);
    }
    return out;
  }

  function renderGroupBy() {
    const vary = varyingFields();
    const fields = [...new Set([...CONFIG_GROUP_FIELDS.slice(0, 5), ...vary, ...(state.groupBy || [])])];
    const allFields = [...new Set([...state.runs.values()].flatMap((r) => Object.keys(r.config || {})))].filter((f) => !fields.includes(f)).sort();
    groupEl.innerHTML = fields.map((f) => `<label class="chip${vary.includes(f) ? " varies" : ""}${state.groupBy.includes(f) ? " on" : ""}" title="${vary.includes(f) ? "differs between the selected runs" : "same for every selected run"}"><input type="checkbox" value="${esc(f)}"${state.groupBy.includes(f) ? " checked" : ""}>${esc(f)}</label>`).join("")
      + (allFields.length ? `<select class="chip-more" aria-label="Group by another config field"><option value="">+ field…</option>${allFields.map((f) => `<option>${esc(f)}</option>`).join("")}</select>` : "")
      + `<span class="muted small" style="align-self:center;margin-left:6px">• differs between runs</span>`;
  }

  function renderRuns() {
    const rows = ids.map((id) => {
      const r = state.runs.get(id);
      if (!r) return `<tr><td>#${id}</td><td colspan="6" class="muted">not found</td></tr>`;
      const c = r.config || {};
      return `<tr><td><a href="#/runs/${id}">#${id}</a></td><td>${statusBadge(r.status)}</td><td>${esc(c.task)}</td><td>${esc(c.critic)}</td><td class="num">${fmtNum(c.dropout)}</td><td>${esc(c.goal_selection)}</td><td class="num">${c.seed ?? "–"}</td><td class="num">${fmtPct(r.latest_test_success)}</td></tr>`;
    }).join("");
    runsEl.classList.remove("muted");
    runsEl.innerHTML = `<div class="table-wrap"><table class="groups-table"><thead><tr><th>Run</th><th>Status</th><th>Task</th><th>Critic</th><th class="num">Dropout</th><th>Goal sel.</th><th class="num">Seed</th><th class="num">Test succ.</th></tr></thead><tbody>${rows}</tbody></table></div>`;
  }

  async function loadRuns() {
    const results = await Promise.allSettled(ids.map((id) => api(`/api/runs/${id}`)));
    results.forEach((r, i) => { if (r.status === "fulfilled" && r.value) state.runs.set(ids[i], r.value); });
    const missing = results.filter((r) => r.status === "rejected");
    if (missing.length === ids.length) throw missing[0].reason;
  }

  async function fetchCompare(metric) {
    // group_by omitted: the API groups by the fields that differ; "," = one group of all runs
    const groupBy = state.groupBy === null ? undefined : state.groupBy.length ? state.groupBy.join(",") : ",";
    return api("/api/compare", { query: { runs: ids.join(","), metric, group_by: groupBy, smooth: state.smooth, band: state.band === "none" ? "ci" : state.band }, signal: abort.signal });
  }

  async function load() {
    if (abort) abort.abort();
    abort = new AbortController();
    syncQuery();
    msgEl.innerHTML = "";
    const t0 = performance.now();
    try {
      const data = await fetchCompare(state.metric);
      timings.lastFetchMs = performance.now() - t0;
      plotEl.dataset.fetchMs = timings.lastFetchMs.toFixed(1);
      if (disposed) return;
      if (state.groupBy === null) { state.groupBy = Array.isArray(data?.group_by) ? data.group_by : []; syncQuery(); if (state.runs.size) renderGroupBy(); }
      state.data = data;
      state.safe = null;
      draw();
      // obstacle tasks: safe success drawn dashed in the same panels
      const obstacle = (data?.groups || []).some((g) => OBSTACLE_TASKS.has(g.task ?? g.key?.task));
      if (state.metric === "test_success" && obstacle) {
        const safe = await fetchCompare("safe_success").catch(() => null);
        if (disposed || state.data !== data) return;
        state.safe = safe;
        draw();
      }
    } catch (err) {
      if (err.name === "AbortError" || disposed) return;
      if (plotlyReady()) Plotly.purge(plotEl);
      plotEl.style.display = "none";
      msgEl.innerHTML = errorBox(errorMessage(err), `Check the run ids, or pick runs on the <a href="#/runs">Runs</a> page.`);
      tableEl.innerHTML = "";
    }
  }

  function colorKey(g) {
    const k = { ...(g.key || {}) };
    delete k.task;
    return JSON.stringify(k);
  }

  function draw() {
    const groups = (state.data?.groups || []).filter((g) => (g.env_steps || []).length);
    const safeGroups = (state.safe?.groups || []).filter((g) => (g.env_steps || []).length && OBSTACLE_TASKS.has(g.task ?? g.key?.task));
    if (!groups.length) {
      if (plotlyReady()) Plotly.purge(plotEl);
      plotEl.style.display = "none";
      const anyRunning = [...state.runs.values()].some((r) => r.status === "running" || r.status === "queued");
      msgEl.innerHTML = emptyState("No data for this metric yet", `<p>${anyRunning ? "The runs are still going: curves appear after the first evaluation epoch (every <code>eval_every</code> episodes) and update live." : `None of these runs recorded <code>${esc(state.metric)}</code>. Evaluation metrics need at least one evaluation epoch; <code>safe_success</code> exists only on obstacle tasks.`}</p>`);
      tableEl.innerHTML = "";
      return;
    }
    if (!plotlyReady()) { msgEl.innerHTML = errorBox("Plotly did not load (/static/plotly.min.js)."); return; }
    plotEl.style.display = "";
    msgEl.innerHTML = "";
    const t0 = performance.now();
    const taskOf = (g) => g.task ?? g.key?.task ?? "all";
    const tasks = [...new Set(groups.map(taskOf))];
    const colors = new Map();
    for (const g of groups) { const k = colorKey(g); if (!colors.has(k)) colors.set(k, PALETTE[colors.size % PALETTE.length]); }
    let points = 0;
    for (const g of groups) points += g.env_steps.length * (1 + (state.seeds ? (g.seeds || []).length : 0));
    const type = points > 60000 ? "scattergl" : "scatter";
    const traces = [];
    const legendSeen = new Set();
    const addGroup = (g, ti, { safe = false } = {}) => {
      const color = colors.get(colorKey(g)) || PALETTE[0];
      const xa = ti === 0 ? "x" : `x${ti + 1}`;
      const ya = ti === 0 ? "y" : `y${ti + 1}`;
      const x = g.env_steps;
      const label = g.label || JSON.stringify(g.key);
      const lg = colorKey(g);
      const name = safe ? `${label} · safe` : label;
      if (state.seeds && !safe) {
        for (const s of g.seeds || []) {
          traces.push({ type, mode: "lines", x: s.env_steps, y: s.values, xaxis: xa, yaxis: ya, line: { color: hexToRgba(color, 0.28), width: 1 }, hoverinfo: "skip", showlegend: false, legendgroup: lg, name: `run ${s.run} (seed ${s.seed})`, meta: { kind: "seed", run: s.run } });
        }
      }
      if (state.band !== "none") {
        let lo, hi;
        if (state.band === "ci" && g.ci_low && g.ci_high) { lo = g.ci_low; hi = g.ci_high; }
        else if (g.std) { lo = g.mean.map((m, i) => (m === null || g.std[i] === null ? null : m - g.std[i])); hi = g.mean.map((m, i) => (m === null || g.std[i] === null ? null : m + g.std[i])); }
        if (lo && hi) {
          traces.push({ type, mode: "lines", x, y: lo, xaxis: xa, yaxis: ya, line: { width: 0, color }, hoverinfo: "skip", showlegend: false, legendgroup: lg, name: `${name} band low`, meta: { kind: "band-low" } });
          traces.push({ type, mode: "lines", x, y: hi, xaxis: xa, yaxis: ya, line: { width: 0, color }, fill: "tonexty", fillcolor: hexToRgba(color, safe ? 0.1 : 0.18), hoverinfo: "skip", showlegend: false, legendgroup: lg, name: `${name} band`, meta: { kind: "band", band: state.band } });
        }
      }
      const show = !legendSeen.has(name);
      legendSeen.add(name);
      traces.push({
        type, mode: "lines", x, y: g.mean, xaxis: xa, yaxis: ya, name, legendgroup: lg, showlegend: show,
        line: { color, width: 2.4, dash: safe ? "dash" : "solid" },
        customdata: g.n, hovertemplate: `%{y:.3f} (n=%{customdata})<extra>${esc(name)}</extra>`,
        meta: { kind: "mean", group: label, safe },
      });
    };
    tasks.forEach((t, ti) => {
      for (const g of groups.filter((gg) => taskOf(gg) === t)) addGroup(g, ti);
      for (const g of safeGroups.filter((gg) => taskOf(gg) === t)) addGroup(g, ti, { safe: true });
    });
    const metricLabel = METRICS.find((m) => m.value === state.metric)?.label || state.metric;
    const gap = 0.06;
    const w = (1 - gap * (tasks.length - 1)) / tasks.length;
    const layout = {
      margin: { l: 56, r: 16, t: 36, b: 40 },
      paper_bgcolor: "rgba(0,0,0,0)", plot_bgcolor: "#fff",
      font: { family: "Inter, system-ui, sans-serif", size: 12, color: "#1f2937" },
      hovermode: "x unified",
      legend: { orientation: "h", x: 0, y: -0.16, font: { size: 12 } },
      annotations: tasks.map((t, i) => ({ text: `<b>${esc(t)}</b>${OBSTACLE_TASKS.has(t) && safeGroups.length ? " <span style='color:#6b7280'>(dashed: safe success)</span>" : ""}`, x: i * (w + gap) + w / 2, y: 1.0, xref: "paper", yref: "paper", yanchor: "bottom", showarrow: false, font: { size: 13 } })),
      uirevision: `${ids.join(",")}|${state.metric}`,
    };
    tasks.forEach((t, i) => {
      const sfx = i === 0 ? "" : String(i + 1);
      layout[`xaxis${sfx}`] = { domain: [i * (w + gap), i * (w + gap) + w], anchor: `y${sfx}`, title: { text: "env steps", font: { size: 11 } }, gridcolor: "#eef0f4", zeroline: false };
      layout[`yaxis${sfx}`] = { anchor: `x${sfx}`, gridcolor: "#eef0f4", zeroline: false, ...(RATE.has(state.metric) ? { range: [-0.02, 1.02], tickformat: ".0%" } : {}), ...(i === 0 ? { title: { text: metricLabel + (state.smooth ? " (MA 50)" : ""), font: { size: 11 } } } : {}) };
    });
    plotEl.style.height = tasks.length > 3 ? "400px" : "460px";
    Plotly.react(plotEl, traces, layout, PLOT_CONFIG);
    timings.lastDrawMs = performance.now() - t0;
    timings.traces = traces.length;
    timings.points = points;
    plotEl.dataset.drawMs = timings.lastDrawMs.toFixed(1);
    plotEl.dataset.traces = String(traces.length);

    // groups summary (the API's last points)
    const last = (arr) => { for (let i = (arr || []).length - 1; i >= 0; i--) if (arr[i] !== null && arr[i] !== undefined) return [arr[i], i]; return [null, -1]; };
    const fmt = RATE.has(state.metric) ? (v) => (v === null ? "–" : `${(v * 100).toFixed(1)}%`) : (v) => fmtNum(v);
    tableEl.innerHTML = `<div class="table-wrap"><table class="groups-table"><thead><tr><th>Group</th><th>Task</th><th class="num">Seeds (n)</th><th class="num">Final mean</th><th class="num">${state.band === "std" ? "± std" : "95% CI"}</th><th class="num">at env steps</th><th>Runs</th></tr></thead><tbody>${groups.map((g) => {
      const [m, i] = last(g.mean);
      const band = i < 0 ? "–" : state.band === "std" ? `± ${fmt(g.std?.[i] ?? null)}` : `${fmt(g.ci_low?.[i] ?? null)} – ${fmt(g.ci_high?.[i] ?? null)}`;
      const color = colors.get(colorKey(g));
      return `<tr><td><span class="swatch" style="background:${color}"></span>${esc(g.label)}</td><td>${esc(taskOf(g))}</td><td class="num">${i >= 0 ? g.n?.[i] ?? (g.runs || []).length : "–"}</td><td class="num"><strong>${fmt(m)}</strong></td><td class="num">${band}</td><td class="num">${i >= 0 ? fmtNum(g.env_steps[i]) : "–"}</td><td>${(g.runs || []).map((r) => `<a href="#/runs/${r}">#${r}</a>`).join(" ")}</td></tr>`;
    }).join("")}</tbody></table></div>`;
  }

  // ----- controls -----
  el.querySelector("#metric").addEventListener("change", (e) => { state.metric = e.target.value; load(); });
  el.querySelector("#cmp-controls").addEventListener("click", (e) => {
    const b = e.target.closest(".seg button");
    if (!b) return;
    const which = b.parentElement.dataset.seg;
    for (const x of b.parentElement.querySelectorAll("button")) x.setAttribute("aria-pressed", String(x === b));
    if (which === "band") { const prev = state.band; state.band = b.dataset.value; if (prev !== "none" && state.band !== "none" && state.band !== prev) load(); else { syncQuery(); draw(); } }
    if (which === "smooth") { state.smooth = Number(b.dataset.value); load(); }
  });
  el.querySelector("#seeds-toggle").addEventListener("change", (e) => { state.seeds = e.target.checked; syncQuery(); if (state.data) draw(); });
  groupEl.addEventListener("change", (e) => {
    if (e.target.classList.contains("chip-more")) {
      if (!e.target.value) return;
      state.groupBy = [...state.groupBy, e.target.value];
      renderGroupBy();
      load();
      return;
    }
    state.groupBy = [...groupEl.querySelectorAll("input:checked")].map((i) => i.value);
    for (const c of groupEl.querySelectorAll(".chip")) c.classList.toggle("on", c.querySelector("input").checked);
    load();
  });

  // ----- first load: the runs (table, chips) and the curves in parallel -----
  const runsLoaded = loadRuns().then(() => null, (err) => err);
  await load();
  const runsErr = await runsLoaded;
  if (runsErr) {
    el.querySelector("#cmp-controls").hidden = true;
    if (plotlyReady()) Plotly.purge(plotEl);
    plotEl.style.display = "none";
    msgEl.innerHTML = errorBox(errorMessage(runsErr), `None of the runs ${esc(ids.join(", "))} could be loaded. Pick runs on the <a href="#/runs">Runs</a> page.`);
    runsEl.textContent = "";
    tableEl.innerHTML = "";
    return () => { disposed = true; };
  }
  if (state.groupBy === null) {
    // fields that vary, minus those that only restate an earlier one (e.g. goal_selection follows critic for nn)
    const cfgs = [...state.runs.values()].map((r) => r.config || {});
    const distinct = (fs) => new Set(cfgs.map((c) => fs.map((f) => JSON.stringify(c[f])).join("|"))).size;
    const chosen = [];
    for (const f of varyingFields().filter((x) => x !== "seed" && x !== "task")) {
      if (distinct([...chosen, f]) > distinct(chosen)) chosen.push(f);
    }
    state.groupBy = chosen.length ? chosen : ["critic"];
  }
  renderGroupBy();
  renderRuns();
  // the empty-state hint depends on the runs' status; curves themselves do not
  if (state.data && !(state.data.groups || []).some((g) => (g.env_steps || []).length)) draw();

  // live: refetch (throttled) while any of these runs changes
  const refetch = throttle(() => { if (!disposed) load(); }, 3000);
  const off = onRun((run) => {
    if (!state.runs.has(run.id)) return;
    const prev = state.runs.get(run.id);
    state.runs.set(run.id, { ...prev, ...run });
    if (prev.status !== run.status || prev.latest_test_success !== run.latest_test_success || prev.episodes !== run.episodes) {
      renderRuns();
      refetch();
    }
  });
  const onResize = () => { if (plotlyReady() && plotEl.data) Plotly.Plots.resize(plotEl); };
  window.addEventListener("resize", onResize);

  return () => {
    disposed = true;
    off();
    refetch.cancel();
    window.removeEventListener("resize", onResize);
    if (abort) abort.abort();
    if (plotlyReady()) Plotly.purge(plotEl);
  };
}
