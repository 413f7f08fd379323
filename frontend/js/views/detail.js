// Run detail (#/runs/{id}): header + actions, learning curves (live, incremental
// via metrics?since=), the 2-D uncertainty heatmap with an episode slider
// (paper Fig. 3a / 5a), a second run side by side, and Table II as a map.
import { api, errorMessage, getSchema } from "../api.js";
import { onRun, onRunDeleted, eventsState } from "../sse.js";
import {
  esc, fmtDuration, fmtNum, fmtPct, fmtSteps, fmtTime, runElapsed, runProgress, statusBadge,
  toast, errorBox, emptyState, movingAverage, PLOT_CONFIG, baseLayout, throttle, OBSTACLE_TASKS, plotlyReady,
} from "../util.js";
import { loadGrids, updateGrids, forgetGrids, frameAtEpisode } from "../grids.js";
import { computeRiskMap, autoBlock, QUADRANTS } from "../riskmap.js";

export const timings = { lastFrameMs: null, frames: [] };

const DROPOUT_COLORS = ["#7c3aed", "#db2777", "#0891b2", "#65a30d", "#ea580c", "#475569", "#2563eb", "#dc2626"];
const HEAT_COLORSCALE = "Viridis";

function lastValue(arr, key) {
  for (let i = arr.length - 1; i >= 0; i--) { const v = arr[i][key]; if (v !== null && v !== undefined && Number.isFinite(v)) return v; }
  return null;
}

export async function mount(el, ctx) {
  const runId = Number(ctx.params.id);
  const S = {
    run: null,
    episodes: new Map(), // episode index -> row
    evals: new Map(), // epoch -> row
    nextSince: 0,
    grids: null, // GridSet
    other: null, // GridSet of the comparison run
    otherId: null,
    frame: 0,
    playing: null,
    follow: true,
    defaults: {},
    disposed: false,
    riskThreshold: 0,
    riskBlock: 0, // 0 = auto
  };
  const disposers = [];

  el.innerHTML = `<p class="loading">Loading run #${runId}…</p>`;
  try {
    S.run = await api(`/api/runs/${runId}`);
  } catch (err) {
    el.innerHTML = `<div class="page-head"><div><h1>Run #${runId}</h1></div><div class="page-actions"><a class="btn" href="#/runs">← Runs</a></div></div>` +
      (err.status === 404 ? emptyState(`Run #${runId} does not exist`, `<p>It may have been deleted. Go back to the <a href="#/runs">runs</a> or <a href="#/new">launch a new one</a>.</p>`) : errorBox(errorMessage(err), `<a href="#/runs">Back to the runs</a>`));
    return () => {};
  }
  getSchema().then((s) => { for (const [k, p] of Object.entries(s.properties || {})) S.defaults[k] = p.default; renderConfig(); }).catch(() => {});

  const cfg = S.run.config || {};
  const isObstacle = OBSTACLE_TASKS.has(cfg.task);
  el.innerHTML = `
  <div class="detail-head">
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
    <div class="section-title"><h2 id="h-curves">Learning curves</h2><span class="muted small" id="curves-note"></span></div>
    <div id="curves-empty"></div>
    <div class="plot-grid" id="curves">
      <div class="card plot-card"><h3>Success</h3><div class="plot" id="p-success" style="height:280px"></div></div>
      <div class="card plot-card"><h3>Return</h3><div class="plot" id="p-return" style="height:280px"></div></div>
      <div class="card plot-card"><h3>Critic / actor loss</h3><div class="plot" id="p-loss" style="height:280px"></div></div>
      <div class="card plot-card"><h3>Mean Q</h3><div class="plot" id="p-q" style="height:280px"></div></div>
      <div class="card plot-card"><h3>Uncertainty σ</h3><div class="plot" id="p-sigma" style="height:280px"></div></div>
      <div class="card plot-card"><h3>Collisions${isObstacle ? "" : ' <span class="muted small">(no obstacle on this task)</span>'}</h3><div class="plot" id="p-coll" style="height:280px"></div></div>
      <div class="card plot-card" id="card-dropout" hidden><h3>Learned dropout rates</h3><div class="plot" id="p-dropout" style="height:280px"></div></div>
    </div>
  </section>

  <section aria-labelledby="h-heat" style="margin-top:22px">
    <div class="section-title"><h2 id="h-heat">Uncertainty heatmap <span class="muted small">(paper Fig. 3a / 5a)</span></h2>
      <label class="ctl small">Side by side with <select id="other-run" aria-label="Second run to show side by side"><option value="">— another run —</option></select></label></div>
    <div id="heat-body"><p class="loading">Loading grids…</p></div>
  </section>

  <section aria-labelledby="h-risk" style="margin-top:22px">
    <div class="section-title"><h2 id="h-risk">Uncertainty × risk map <span class="muted small">(paper Table II)</span></h2></div>
    <div id="risk-body"></div>
  </section>

  <section aria-labelledby="h-config" style="margin-top:22px">
    <div class="section-title"><h2 id="h-config">Config</h2><span class="muted small">values that differ from the defaults are highlighted</span></div>
    <div class="card card-pad"><div class="config-cols" id="d-config"></div></div>
  </section>`;

  const $ = (s) => el.querySelector(s);

  // ------------------------------------------------------------ header
  function setHtml(node, html) { if (node && node.__html !== html) { node.__html = html; node.innerHTML = html; } }
  function renderHeader() {
    const r = S.run;
    const c = r.config || {};
    setHtml($("#d-title"), `#${r.id} <span class="run-title-name">${esc(r.name || `${c.task}/${c.critic}`)}</span> ${statusBadge(r.status)}`);
    const el2 = runElapsed(r);
    setHtml($("#d-meta"), [
      `task <strong>${esc(c.task)}</strong>`, `critic <strong>${esc(c.critic)}</strong>`, `seed ${esc(c.seed)}`,
      r.sweep_id ? `<a href="#/runs?sweep=${r.sweep_id}">sweep #${r.sweep_id}</a>` : null,
      `created ${fmtTime(r.created_at)}`, r.started_at ? `ran ${fmtDuration(el2)}` : null,
      r.worker ? `worker ${esc(r.worker)}` : null, r.attempts ? `attempt ${r.attempts}` : null,
      r.code_version ? `code ${esc(String(r.code_version).slice(0, 10))}` : null,
      (r.tags || []).length ? r.tags.map((t) => `<span class="tag">${esc(t)}</span>`).join("") : null,
    ].filter(Boolean).map((x) => `<span>${x}</span>`).join(""));
    const { frac, eta, done, total } = runProgress(r);
    setHtml($("#d-progress"), `<div class="progress" role="progressbar" aria-valuemin="0" aria-valuemax="100" aria-valuenow="${Math.round(frac * 100)}" aria-label="Progress"><div class="progress-bar status-${esc(r.status)}" style="width:${(frac * 100).toFixed(1)}%"></div></div>
      <div class="progress-text"><span>${fmtSteps(done)} / ${fmtSteps(total)} env steps · ${r.episodes ?? 0} episodes</span><span>${r.status === "running" ? (eta !== null ? `ETA ${fmtDuration(eta)}` : "starting…") : ""}</span></div>`);
    const canCancel = r.status === "queued" || r.status === "running";
    const canRetry = r.status === "failed" || r.status === "cancelled";
    setHtml($("#d-actions"), `
      ${canCancel ? `<button type="button" class="btn" data-act="cancel"${r.cancel_requested ? " disabled" : ""}>${r.cancel_requested ? "Cancelling…" : "Cancel"}</button>` : ""}
      ${canRetry ? `<button type="button" class="btn" data-act="retry">Retry</button>` : ""}
      <a class="btn" href="#/new?from=${r.id}">Clone…</a>
      <a class="btn" href="/api/runs/${r.id}/metrics.csv" download>CSV</a>
      ${r.status !== "running" || r.cancel_requested ? `<button type="button" class="btn btn-danger-ghost" data-act="delete">Delete</button>` : ""}`);
    setHtml($("#d-error"), r.error || r.traceback
      ? `<div class="error-box" role="alert"><strong>Run failed:</strong> <span>${esc(r.error || "")}</span>${r.traceback ? `<details><summary>Traceback</summary><pre class="error-pre">${esc(r.traceback)}</pre></details>` : ""}</div>`
      : "");
  }
  $("#d-actions").addEventListener("click", async (e) => {
    const b = e.target.closest("button[data-act]");
    if (!b) return;
    const act = b.dataset.act;
    if (act === "delete" && !confirm(`Delete run #${runId} and all its metrics?`)) return;
    b.disabled = true;
    try {
      if (act === "delete") {
        await api(`/api/runs/${runId}`, { method: "DELETE" });
        toast(`Run #${runId} deleted`, "ok");
        location.hash = "#/runs";
        return;
      }
      const res = await api(`/api/runs/${runId}/${act}`, { method: "POST" });
      const upd = res && res.id !== undefined ? res : res?.run;
      if (upd) S.run = { ...S.run, ...upd };
      if (act === "retry") { S.episodes.clear(); S.evals.clear(); S.nextSince = 0; }
      toast(act === "cancel" ? "Cancel requested" : "Queued again; resumes from the last checkpoint", "ok");
      renderHeader();
    } catch (err) {
      toast(`${act}: ${errorMessage(err)}`, "error", 8000);
      b.disabled = false;
    }
  });

  function renderStats() {
    const eps = [...S.episodes.values()];
    const evs = [...S.evals.values()];
    const recent = eps.slice(-50);
    const trainSucc = recent.length ? recent.reduce((a, r) => a + (r.success ? 1 : 0), 0) / recent.length : null;
    const collRate = recent.length ? recent.filter((r) => (r.collisions || 0) > 0).length / recent.length : null;
    const items = [
      ["Env steps", fmtSteps(S.run.env_steps ?? 0)],
      ["Episodes", fmtNum(S.run.episodes ?? eps.length)],
      ["Test success", fmtPct(S.run.latest_test_success ?? lastValue(evs, "test_success"))],
      isObstacle ? ["Safe success", fmtPct(lastValue(evs, "safe_success"))] : ["Train success (last 50)", fmtPct(trainSucc)],
      ["Mean σ (last)", fmtNum(lastValue(eps, "sigma_mean"))],
      isObstacle ? ["Collision episodes (last 50)", fmtPct(collRate)] : ["Critic loss (last)", fmtNum(lastValue(eps, "critic_loss"))],
    ];
    $("#d-stats").innerHTML = items.map(([l, v]) => `<div class="card stat"><div class="label">${esc(l)}</div><div class="value">${v}</div></div>`).join("");
  }

  function renderConfig() {
    const c = S.run.config || {};
    $("#d-config").innerHTML = Object.entries(c).map(([k, v]) => {
      const d = S.defaults[k];
      const nondef = d !== undefined && JSON.stringify(d) !== JSON.stringify(v);
      const shown = Array.isArray(v) ? `(${v.join(", ")})` : v === null ? "auto" : typeof v === "number" ? fmtNum(v, 6) : String(v);
      return `<div class="cfg-row${nondef ? " nondefault" : ""}" title="${nondef ? `default ${esc(JSON.stringify(d))}` : "default"}"><span class="k">${esc(k)}</span><span class="v">${esc(shown)}</span></div>`;
    }).join("");
  }

  // ------------------------------------------------------------ curves
  function drawCurves() {
    if (!plotlyReady()) { $("#curves-empty").innerHTML = errorBox("Plotly did not load (/static/plotly.min.js)."); return; }
    const eps = [...S.episodes.values()].sort((a, b) => a.episode - b.episode);
    const evs = [...S.evals.values()].sort((a, b) => a.epoch - b.epoch);
    const curves = $("#curves");
    if (!eps.length && !evs.length) {
      curves.hidden = true;
      $("#curves-empty").innerHTML = emptyState(S.run.status === "queued" ? "Waiting for a worker" : "No metrics yet",
        S.run.status === "queued" ? `<p>This run is queued. It starts when a worker is free (<code>ugarl serve --workers N</code> or <code>ugarl worker</code>); this page updates live.</p>`
          : S.run.status === "running" ? `<p>The first episode is in progress; curves appear here as episodes finish.</p>`
            : `<p>This run recorded no metrics. ${S.run.status === "failed" ? "See the error above, fix the config and retry." : ""}</p>`);
      return;
    }
    curves.hidden = false;
    $("#curves-empty").innerHTML = "";
    const ex = eps.map((r) => r.env_steps);
    const win = Math.max(1, Math.min(50, Math.ceil(eps.length / 5)));
    const evx = evs.map((r) => r.env_steps);
    const line = (x, y, name, color, extra = {}) => ({ type: "scatter", mode: x.length < 3 ? "lines+markers" : "lines", x, y, name, line: { color, width: 2 }, ...extra });
    const L = (extra) => baseLayout({ margin: { l: 50, r: 14, t: 8, b: 34 }, legend: { orientation: "h", y: -0.24, x: 0, font: { size: 11 } }, xaxis: { title: { text: "env steps", font: { size: 11 } }, gridcolor: "#eef0f4", zeroline: false }, uirevision: "keep", ...extra });
    const finite = (t) => (t.y || []).some((v) => v !== null && v !== undefined && Number.isFinite(v));
    const react = (div, traces, layout, emptyText = "no values yet: recorded once the first gradient updates ran") => {
      const empty = !traces.some(finite);
      layout.annotations = empty ? [{ text: emptyText, xref: "paper", yref: "paper", x: 0.5, y: 0.5, showarrow: false, font: { color: "#6b7280", size: 12 } }] : [];
      Plotly.react(div, traces, layout, PLOT_CONFIG);
    };
    $("#curves-note").textContent = `${eps.length} episodes · ${evs.length} evaluation epochs · train curves are moving averages over ${win} episode${win === 1 ? "" : "s"}`;

    const succ = [
      line(ex, movingAverage(eps.map((r) => r.success), win), `train success (MA ${win})`, "#94a3b8"),
      line(evx, evs.map((r) => r.test_success), "test success", "#2563eb", { mode: "lines+markers", marker: { size: 5 } }),
    ];
    if (isObstacle) succ.push(line(evx, evs.map((r) => r.safe_success), "safe success", "#059669", { mode: "lines+markers", marker: { size: 5 }, line: { color: "#059669", width: 2, dash: "dash" } }));
    react($("#p-success"), succ, L({ yaxis: { range: [-0.03, 1.03], tickformat: ".0%", gridcolor: "#eef0f4" } }));
    react($("#p-return"), [
      line(ex, movingAverage(eps.map((r) => r.return), win), `train return (MA ${win})`, "#94a3b8"),
      line(evx, evs.map((r) => r.test_return), "test return", "#7c3aed", { mode: "lines+markers", marker: { size: 5 } }),
    ], L());
    react($("#p-loss"), [
      line(ex, eps.map((r) => r.critic_loss), "critic loss", "#dc2626"),
      line(ex, eps.map((r) => r.actor_loss), "actor loss", "#d97706", { yaxis: "y2" }),
    ], L({ yaxis: { title: { text: "critic", font: { size: 10 } }, gridcolor: "#eef0f4" }, yaxis2: { overlaying: "y", side: "right", title: { text: "actor", font: { size: 10 } }, showgrid: false }, margin: { l: 50, r: 44, t: 8, b: 34 } }));
    react($("#p-q"), [line(ex, eps.map((r) => r.q_mean), "mean Q (batch)", "#0891b2")], L());
    react($("#p-sigma"), [
      line(ex, eps.map((r) => r.sigma_mean), "σ of Q (training batch)", "#7c3aed"),
      line(ex, eps.map((r) => r.score_chosen), "σ of the chosen goal", "#dc2626", { mode: "markers", marker: { size: 3 } }),
      line(ex, eps.map((r) => r.score_mean), "mean σ of the candidates", "#64748b", { line: { color: "#64748b", width: 1.5, dash: "dot" } }),
    ], L(), cfg.critic === "nn" ? "the nn critic has no predictive σ" : undefined);
    react($("#p-coll"), [
      { type: "bar", x: ex, y: eps.map((r) => r.collisions ?? 0), name: "collision steps", marker: { color: "rgba(220,38,38,0.45)" } },
      line(ex, movingAverage(eps.map((r) => ((r.collisions || 0) > 0 ? 1 : 0)), win), `episodes with a collision (MA ${win})`, "#7f1d1d", { yaxis: "y2" }),
    ], L({ bargap: 0, yaxis: { title: { text: "steps in contact", font: { size: 10 } }, gridcolor: "#eef0f4", rangemode: "tozero" }, yaxis2: { overlaying: "y", side: "right", range: [0, 1], tickformat: ".0%", showgrid: false }, margin: { l: 50, r: 44, t: 8, b: 34 } }));
    const withRates = eps.filter((r) => Array.isArray(r.dropout_rates) && r.dropout_rates.length);
    const dcard = $("#card-dropout");
    // learned rates: concrete dropout (fixed-rate critics may report their constant p too)
    const varies = withRates.length > 1 && withRates.some((r) => JSON.stringify(r.dropout_rates) !== JSON.stringify(withRates[0].dropout_rates));
    if (withRates.length && (cfg.critic === "concrete_dropout" || varies)) {
      dcard.hidden = false;
      const nl = Math.max(...withRates.map((r) => r.dropout_rates.length));
      const tr = [];
      for (let i = 0; i < nl; i++) tr.push(line(withRates.map((r) => r.env_steps), withRates.map((r) => r.dropout_rates[i] ?? null), `layer ${i + 1}`, DROPOUT_COLORS[i % DROPOUT_COLORS.length]));
      react($("#p-dropout"), tr, L({ yaxis: { title: { text: "p", font: { size: 10 } }, gridcolor: "#eef0f4", rangemode: "tozero" } }));
    } else dcard.hidden = true;
  }

  async function fetchMetrics() {
    const data = await api(`/api/runs/${runId}/metrics`, { query: { since: S.nextSince } });
    let added = 0;
    for (const r of data?.episodes || []) { if (!S.episodes.has(r.episode)) added++; S.episodes.set(r.episode, r); if (r.episode + 1 > S.nextSince) S.nextSince = r.episode + 1; }
    for (const r of data?.evaluations || []) { if (!S.evals.has(r.epoch)) added++; S.evals.set(r.epoch, r); }
    return added;
  }

  // ------------------------------------------------------------ heatmap
  const heatBody = $("#heat-body");
  let heatEl = null, heatEl2 = null;

  function markerTraces(g) {
    const ip = g.initial_pos, goal = g.goal;
    return [
      { type: "scatter", mode: "markers", x: ip ? [ip[0]] : [], y: ip ? [ip[1]] : [], name: "initial gripper", marker: { color: "#2563eb", size: 13, line: { color: "#fff", width: 2 } }, hovertemplate: "initial gripper<br>(%{x:.3f}, %{y:.3f})<extra></extra>" },
      { type: "scatter", mode: "markers", x: goal ? [goal[0]] : [], y: goal ? [goal[1]] : [], name: "chosen goal", marker: { color: "#ef4444", size: 13, symbol: "circle", line: { color: "#fff", width: 2 } }, hovertemplate: "chosen goal<br>(%{x:.3f}, %{y:.3f})<extra></extra>" },
    ];
  }
  // Slider frames move the two markers as HTML dots over the plot (no Plotly call),
  // so a frame costs one Plotly.restyle of z.
  function placeMarkers(div, g) {
    const box = div.parentElement;
    const fl = div._fullLayout;
    if (!box || !fl || !fl.xaxis || !fl.yaxis) return;
    const xa = fl.xaxis, ya = fl.yaxis;
    const put = (cls, p, label) => {
      const m = box.querySelector(cls);
      if (!m) return;
      if (!p) { m.hidden = true; m.removeAttribute("data-x"); m.removeAttribute("data-y"); return; }
      const px = xa._offset + xa.l2p(p[0]);
      const py = ya._offset + ya.l2p(p[1]);
      const inside = px >= xa._offset - 1 && px <= xa._offset + xa._length + 1 && py >= ya._offset - 1 && py <= ya._offset + ya._length + 1;
      m.hidden = !inside;
      m.style.transform = `translate(${px.toFixed(1)}px, ${py.toFixed(1)}px)`;
      m.dataset.x = String(p[0]);
      m.dataset.y = String(p[1]);
      m.title = `${label} (${fmtNum(p[0])}, ${fmtNum(p[1])})`;
    };
    put(".m-init", g.initial_pos, "initial gripper");
    put(".m-goal", g.goal, "chosen goal");
  }
  function attachMarkers(div, getGrid) {
    const redo = () => { const g = getGrid(); if (g) placeMarkers(div, g); };
    div.on("plotly_afterplot", redo);
    div.on("plotly_relayout", redo);
    redo();
  }
  function obstacleShapes(g) {
    const o = g.obstacle;
    return o ? [{ type: "rect", xref: "x", yref: "y", x0: o[0], x1: o[1], y0: o[2], y1: o[3], line: { color: "#111827", width: 2 }, fillcolor: "rgba(17,24,39,0.55)" }] : [];
  }
  /** Width that fits the plot area to the grid's aspect ratio (equal metres on both axes). */
  function heatWidth(g, { colorbar = true, height = 430 } = {}) {
    const [x0, x1, y0, y1] = g.extent;
    const aspect = Math.abs((x1 - x0) / (y1 - y0)) || 1;
    return Math.round(Math.max(320, Math.min(640, (height - 74) * aspect + 64 + (colorbar ? 96 : 0))));
  }
  const MARKER_LEGEND = `<div class="heat-legend small"><span><i class="dot dot-init"></i>initial gripper</span><span><i class="dot dot-goal"></i>chosen goal</span><span class="obst-key"><i class="sq"></i>obstacle</span></div>`;

  function heatLayout(set, g, title) {
    const [x0, x1, y0, y1] = g.extent;
    return {
      margin: { l: 54, r: 10, t: 30, b: 44 }, paper_bgcolor: "rgba(0,0,0,0)", plot_bgcolor: "#fff",
      font: { family: "Inter, system-ui, sans-serif", size: 12, color: "#1f2937" },
      title: { text: title, font: { size: 13 }, x: 0.02, xanchor: "left" },
      xaxis: { title: { text: "x (m)", font: { size: 11 } }, range: [x0, x1], constrain: "domain", zeroline: false, showgrid: false },
      yaxis: { title: { text: "y (m)", font: { size: 11 } }, range: [y0, y1], scaleanchor: "x", scaleratio: 1, constrain: "domain", zeroline: false, showgrid: false },
      shapes: obstacleShapes(g),
      showlegend: false,
      hovermode: "closest",
    };
  }
  function heatTraces(set, g) {
    return [{
      type: "heatmap", x: g.xs, y: g.ys, z: g.z, zmin: set.zmin, zmax: set.zmax, zauto: false,
      colorscale: HEAT_COLORSCALE, colorbar: { title: { text: "σ of Q", side: "right" }, thickness: 12, len: 0.9 },
      hovertemplate: "x %{x:.3f}, y %{y:.3f}<br>σ %{z:.4g}<extra></extra>", showscale: true, name: "σ",
    }];
  }
  function panelTitle(run, set) {
    const c = run?.config || {};
    return `#${set.runId} ${c.critic ?? ""}${c.critic === "mc_dropout" || c.critic === "concrete_dropout" ? ` p=${c.dropout}` : ""}`;
  }

  let otherRun = null;
  function renderHeatShell() {
    const set = S.grids;
    if (!set || !set.grids.length) {
      const c = S.run.config || {};
      const planar = String(c.task).endsWith("_2d");
      if (c.critic === "nn") {
        heatBody.innerHTML = emptyState("No uncertainty for the nn critic", `<p>A plain MLP critic has no predictive variance, so this run records no σ grids. Launch the same config with <code>mc_dropout</code>, <code>ensemble</code> or <code>concrete_dropout</code> (<a href="#/new?from=${runId}">clone it</a>) to see the map.</p>`);
        heatEl = heatEl2 = null;
        return;
      }
      heatBody.innerHTML = emptyState("No uncertainty grids yet", `<p>${c.grid_every === 0 && !planar ? "This run has <code>grid_every = 0</code>, so it records no grids. Launch a run with <code>grid_every &gt; 0</code> (or a 2-D task) to see the map." : planar ? "2-D tasks record one grid per training episode; the first appears when the first episode ends." : `3-D tasks record a grid every <code>grid_every</code> = ${esc(c.grid_every)} episodes.`}${S.run.status === "queued" ? " The run is still queued." : ""}</p>`);
      heatEl = heatEl2 = null;
      return;
    }
    const flat = !set.finite || set.zmax - set.zmin < 1e-8;
    heatBody.innerHTML = `
      <div class="card player" role="group" aria-label="Episode player">
        <button type="button" class="btn btn-sm" id="play-btn" aria-label="Play">▶ Play</button>
        <input type="range" id="ep-slider" min="0" max="${set.grids.length - 1}" step="1" value="${S.frame}" aria-label="Episode">
        <span class="ep-label" id="ep-label"></span>
        <label class="small muted">speed <select id="play-speed"><option value="400">slow</option><option value="150" selected>normal</option><option value="50">fast</option></select></label>
      </div>
      ${flat ? `<p class="notice small">${set.finite ? `σ is the same everywhere in these grids (${fmtNum(set.zmin)}).` : "These grids hold no finite σ values."} ${S.run.config?.critic === "nn" ? "The plain nn critic has no predictive variance; use mc_dropout, ensemble or concrete_dropout." : ""}</p>` : ""}
      <div class="heat-wrap">
        <div class="card heat-panel"><div class="heat-box" style="width:${heatWidth(set.grids[0])}px"><div class="heat-plot" id="heat-1" role="img" aria-label="Uncertainty heatmap of run ${runId}"></div><span class="marker m-init" hidden></span><span class="marker m-goal" hidden></span></div>${MARKER_LEGEND}</div>
        <div class="card heat-panel" id="heat-2-panel" hidden><div class="heat-box" style="width:${heatWidth(set.grids[0])}px"><div class="heat-plot" id="heat-2" role="img" aria-label="Uncertainty heatmap of the second run"></div><span class="marker m-init" hidden></span><span class="marker m-goal" hidden></span></div>${MARKER_LEGEND}</div>
      </div>
      <p class="muted small">Colour range fixed over all ${set.grids.length} grid${set.grids.length === 1 ? "" : "s"} of each run (σ ${fmtNum(set.zmin)} – ${fmtNum(set.zmax)}), so frames are comparable. Blue: initial gripper position; red: the goal chosen for that episode${set.grids.some((g) => g.obstacle) ? "; black: obstacle" : ""}.</p>`;
    heatEl = $("#heat-1");
    heatEl2 = $("#heat-2");
    if (!set.grids.some((x) => x.obstacle)) for (const k of heatBody.querySelectorAll(".obst-key")) k.hidden = true;
    const g = set.grids[S.frame];
    Plotly.newPlot(heatEl, heatTraces(set, g), heatLayout(set, g, panelTitle(S.run, set)), { ...PLOT_CONFIG, responsive: true });
    attachMarkers(heatEl, () => S.grids && S.grids.grids[S.frame]);
    if (S.other) drawOther(true);
    $("#ep-slider").addEventListener("input", (e) => { S.follow = false; stopPlay(); showFrame(Number(e.target.value)); });
    $("#play-btn").addEventListener("click", () => (S.playing ? stopPlay() : startPlay()));
    $("#play-speed").addEventListener("change", () => { if (S.playing) { stopPlay(); startPlay(); } });
    updateLabel();
  }

  function updateLabel() {
    const set = S.grids;
    const g = set.grids[S.frame];
    const lab = $("#ep-label");
    if (lab) lab.textContent = `episode ${g.episode} · frame ${S.frame + 1}/${set.grids.length}`;
  }

  function drawOther(fresh) {
    const panel = $("#heat-2-panel");
    if (!panel) return;
    if (!S.other || !S.other.grids.length) {
      panel.hidden = !S.otherId;
      if (S.otherId && heatEl2) heatEl2.innerHTML = `<div class="empty-state compact"><h2>Run #${S.otherId} has no grids</h2><p>Pick a run with a Bayesian critic that has trained at least one episode.</p></div>`;
      return;
    }
    panel.hidden = false;
    const otherFrame = () => S.other && S.other.grids[frameAtEpisode(S.other, S.grids.grids[S.frame].episode)];
    const g = otherFrame();
    if (fresh || !heatEl2.data) {
      heatEl2.innerHTML = "";
      Plotly.newPlot(heatEl2, heatTraces(S.other, g), heatLayout(S.other, g, panelTitle(otherRun, S.other)), PLOT_CONFIG);
      attachMarkers(heatEl2, otherFrame);
    } else {
      restyleFrame(heatEl2, g);
    }
    heatEl2.dataset.episode = String(g.episode);
  }

  function restyleFrame(div, g) {
    // one Plotly call per frame: z of the heatmap (colour range fixed); markers follow in afterplot
    Plotly.restyle(div, { z: [g.z] }, [0]);
    const obs = JSON.stringify(g.obstacle);
    if (div.dataset.obstacle !== undefined && div.dataset.obstacle !== obs) Plotly.relayout(div, { shapes: obstacleShapes(g) });
    div.dataset.obstacle = obs;
    placeMarkers(div, g);
  }

  function showFrame(i) {
    const set = S.grids;
    if (!set || !heatEl) return;
    i = Math.max(0, Math.min(set.grids.length - 1, i));
    S.frame = i;
    const t0 = performance.now();
    restyleFrame(heatEl, set.grids[i]);
    const dt = performance.now() - t0;
    timings.lastFrameMs = dt;
    timings.frames.push(dt);
    if (timings.frames.length > 200) timings.frames.shift();
    heatEl.dataset.frame = String(i);
    heatEl.dataset.frameMs = dt.toFixed(2);
    if (S.other) drawOther(false);
    const sl = $("#ep-slider");
    if (sl && Number(sl.value) !== i) sl.value = String(i);
    updateLabel();
  }

  function startPlay() {
    const set = S.grids;
    if (!set) return;
    if (S.frame >= set.grids.length - 1) showFrame(0);
    const ms = Number($("#play-speed")?.value) || 150;
    const b = $("#play-btn");
    if (b) { b.textContent = "❚❚ Pause"; b.setAttribute("aria-label", "Pause"); }
    S.playing = setInterval(() => {
      if (S.frame >= S.grids.grids.length - 1) { stopPlay(); return; }
      showFrame(S.frame + 1);
    }, ms);
  }
  function stopPlay() {
    if (S.playing) clearInterval(S.playing);
    S.playing = null;
    const b = $("#play-btn");
    if (b) { b.textContent = "▶ Play"; b.setAttribute("aria-label", "Play"); }
  }
  disposers.push(stopPlay);

  async function initGrids() {
    try {
      S.grids = await loadGrids(runId);
      S.frame = S.grids.grids.length ? S.grids.grids.length - 1 : 0;
      renderHeatShell();
    } catch (err) {
      heatBody.innerHTML = errorBox(errorMessage(err), "The grids come from <code>GET /api/runs/{id}/grids?full=1</code>.");
    }
  }

  async function refreshGrids() {
    if (!S.grids) return;
    const had = S.grids.grids.length;
    const atEnd = S.frame >= had - 1;
    const { set, added } = await updateGrids(runId);
    if (!added) return;
    const rescaled = set.zmin !== S.grids.zmin || set.zmax !== S.grids.zmax;
    S.grids = set;
    if (!had || !heatEl) { S.frame = set.grids.length - 1; renderHeatShell(); return; }
    const sl = $("#ep-slider");
    if (sl) sl.max = String(set.grids.length - 1);
    if (rescaled) Plotly.restyle(heatEl, { zmin: [set.zmin], zmax: [set.zmax] }, [0]);
    if (atEnd && S.follow && !S.playing) showFrame(set.grids.length - 1); else updateLabel();
  }

  // the second run picker: other runs, same task first
  async function fillOtherPicker() {
    const sel = $("#other-run");
    try {
      const [same, all] = await Promise.all([
        api("/api/runs", { query: { task: cfg.task, limit: 200 } }),
        api("/api/runs", { query: { limit: 100 } }),
      ]);
      const seen = new Set([runId]);
      const opt = (r) => { seen.add(r.id); return `<option value="${r.id}">#${r.id} ${esc(r.config?.critic)}${r.config?.dropout !== undefined && String(r.config?.critic).includes("dropout") ? ` p=${r.config.dropout}` : ""} · ${esc(r.config?.task)} · seed ${r.config?.seed} · ${esc(r.status)}</option>`; };
      const a = (same?.runs || []).filter((r) => !seen.has(r.id)).map(opt).join("");
      const b = (all?.runs || []).filter((r) => !seen.has(r.id)).map(opt).join("");
      sel.innerHTML = `<option value="">— another run —</option>${a ? `<optgroup label="Same task (${esc(cfg.task)})">${a}</optgroup>` : ""}${b ? `<optgroup label="Other tasks">${b}</optgroup>` : ""}`;
    } catch { /* picker stays empty */ }
  }
  $("#other-run").addEventListener("change", async (e) => {
    const id = Number(e.target.value) || null;
    S.otherId = id;
    S.other = null;
    otherRun = null;
    if (heatEl2 && plotlyReady()) Plotly.purge(heatEl2);
    if (!id) { const p = $("#heat-2-panel"); if (p) p.hidden = true; return; }
    try {
      [S.other, otherRun] = await Promise.all([loadGrids(id), api(`/api/runs/${id}`)]);
      drawOther(true);
    } catch (err) {
      toast(`Run #${id}: ${errorMessage(err)}`, "error");
    }
  });

  // ------------------------------------------------------------ risk map (Table II)
  const riskBody = $("#risk-body");
  let riskEl = null;
  function drawRisk() {
    const set = S.grids;
    const eps = [...S.episodes.values()];
    if (!set || !set.grids.length || !eps.length) {
      if (riskEl && plotlyReady()) Plotly.purge(riskEl);
      riskEl = null;
      riskBody.innerHTML = S.run.config?.critic === "nn"
        ? emptyState("No risk map for the nn critic", `<p>The map splits cells by the critic's σ; the plain nn critic has none. Use a Bayesian critic.</p>`)
        : emptyState("Not enough training yet", `<p>The map needs an uncertainty grid and training episodes with their chosen goals: every cell is classified by the latest grid's σ (split at the median) and by the collision rate of the episodes whose goal fell in it. It appears once the run has trained${set && !set.grids.length ? " and recorded a grid" : ""}.</p>`);
      return;
    }
    const g = set.grids[set.grids.length - 1];
    const block = S.riskBlock || autoBlock(g.shape, eps.length);
    const rm = computeRiskMap(g, eps, { threshold: S.riskThreshold, block });
    const codes = rm.codes.map((row, r) => row.map((c, k) => (c === null ? null : rm.visits[r][k] ? c : c + 4)));
    const light = ["#bbf7d0", "#fde68a", "#bfdbfe", "#fecaca"];
    const cs = [];
    const colors = [...QUADRANTS.map((q) => q.color), ...light];
    colors.forEach((col, i) => { cs.push([i / 8, col], [(i + 1) / 8, col]); });
    const text = rm.codes.map((row, r) => row.map((c, k) => {
      const n = rm.visits[r][k];
      const q = c === null ? "no σ" : QUADRANTS[c].label;
      return `${q}<br>σ ${fmtNum(g.z[r][k])} (median ${fmtNum(rm.median)})<br>${n ? `${n} episode${n === 1 ? "" : "s"} with a goal here, ${rm.collided[r][k]} collided (${fmtPct(rm.rates[r][k])})` : "no episode chose a goal here"}`;
    }));
    if (!riskEl) {
      riskBody.innerHTML = `<div class="risk-layout">
        <div class="card heat-panel"><div class="heat-box" style="width:${heatWidth(g, { colorbar: false })}px"><div class="heat-plot" id="risk-plot" role="img" aria-label="Uncertainty and risk map"></div></div><div class="heat-legend small"><span><i class="dot dot-init"></i>initial gripper</span>${g.obstacle ? '<span><i class="sq"></i>obstacle</span>' : ""}<span><i class="sq light"></i>lighter: no episode chose a goal here</span></div></div>
        <div class="card card-pad">
          <h3>Table II as a map</h3>
          <div class="legend-quads" id="risk-legend"></div>
          <p class="small muted" style="margin-top:10px">Uncertainty: σ of the latest grid (episode <span id="risk-ep"></span>) above / below its median. Risk: share of training episodes whose chosen goal fell in the cell and that touched the obstacle.</p>
          <label class="small">High risk when the collision rate is
            <select id="risk-threshold"><option value="0">&gt; 0 (any collision)</option><option value="0.25">&gt; 25%</option><option value="0.5">&gt; 50%</option></select></label>
          <label class="small" style="display:block;margin-top:6px">Risk estimated over
            <select id="risk-block"><option value="0">auto blocks</option><option value="1">single cells</option><option value="2">2×2 cells</option><option value="4">4×4 cells</option><option value="8">8×8 cells</option></select></label>
          <p class="small muted" id="risk-summary"></p>
        </div></div>`;
      riskEl = $("#risk-plot");
      $("#risk-threshold").value = String(S.riskThreshold);
      $("#risk-threshold").addEventListener("change", (e) => { S.riskThreshold = Number(e.target.value); drawRisk(); });
      $("#risk-block").addEventListener("change", (e) => { S.riskBlock = Number(e.target.value); drawRisk(); });
    }
    const total = rm.counts.reduce((a, b) => a + b, 0) || 1;
    $("#risk-legend").innerHTML = `<div></div><div class="hdr">Low risk</div><div class="hdr">High risk</div>
      <div class="hdr">Low uncertainty</div><div class="q" style="background:${QUADRANTS[0].color}">${QUADRANTS[0].label}<small>${fmtPct(rm.counts[0] / total)} of cells</small></div><div class="q" style="background:${QUADRANTS[1].color}">${QUADRANTS[1].label}<small>${fmtPct(rm.counts[1] / total)} of cells</small></div>
      <div class="hdr">High uncertainty</div><div class="q" style="background:${QUADRANTS[2].color}">${QUADRANTS[2].label}<small>${fmtPct(rm.counts[2] / total)} of cells</small></div><div class="q" style="background:${QUADRANTS[3].color}">${QUADRANTS[3].label}<small>${fmtPct(rm.counts[3] / total)} of cells</small></div>`;
    $("#risk-ep").textContent = String(g.episode);
    $("#risk-summary").innerHTML = `${rm.episodesUsed} episodes placed on the grid; risk estimated over ${rm.block}×${rm.block}-cell blocks; ${rm.visitedCells} of ${g.shape[0] * g.shape[1]} cells lie in a block some episode chose. Cells in blocks no episode chose are drawn lighter and count as low risk.${isObstacle ? "" : " This task has no obstacle, so no cell is risky."}`;
    const trace = { type: "heatmap", x: g.xs, y: g.ys, z: codes, zmin: 0, zmax: 8, colorscale: cs, showscale: false, text, hovertemplate: "%{text}<extra></extra>", xgap: 0.5, ygap: 0.5 };
    const lay = heatLayout(set, g, `Latest grid · episode ${g.episode}`);
    Plotly.react(riskEl, [trace, ...markerTraces(g).slice(0, 1)], lay, PLOT_CONFIG);
  }

  // ------------------------------------------------------------ live updates
  let busy = false, again = false;
  async function refresh() {
    if (S.disposed) return;
    if (busy) { again = true; return; } // run once more when the current refresh ends
    busy = true;
    again = false;
    try {
      const added = await fetchMetrics();
      if (added) { drawCurves(); renderStats(); }
      await refreshGrids();
      if (added) drawRisk();
    } catch (err) {
      if (!S.disposed) $("#curves-note").textContent = `live update failed: ${errorMessage(err)}`;
    } finally {
      busy = false;
      if (again && !S.disposed) refreshSoon();
    }
  }
  const refreshSoon = throttle(refresh, 1500);
  disposers.push(refreshSoon.cancel);
  disposers.push(onRun((r) => {
    if (r.id !== runId) return;
    const prev = S.run;
    S.run = { ...S.run, ...r };
    renderHeader();
    if (r.status === "queued" && prev.status !== "queued") {
      // retried: rows after the checkpoint are rewritten, so start from scratch
      S.episodes.clear(); S.evals.clear(); S.nextSince = 0;
      forgetGrids(runId);
      initGrids();
    }
    if (r.episodes !== prev.episodes || r.env_steps !== prev.env_steps || r.status !== prev.status) refreshSoon();
  }));
  disposers.push(onRunDeleted((id) => {
    if (id !== runId) return;
    S.run = { ...S.run, status: "deleted" };
    $("#d-error").innerHTML = `<div class="notice" role="status">This run was deleted (from another tab or by a sweep deletion). <a href="#/runs">Back to the runs</a>.</div>`;
    $("#d-actions").innerHTML = `<a class="btn" href="#/runs">← Runs</a>`;
  }));
  // fallback poll while the run is active and SSE is not connected
  const poll = setInterval(async () => {
    const active = S.run.status === "running" || S.run.status === "queued";
    if (!active) return;
    if (eventsState() !== "live") {
      try { S.run = { ...S.run, ...(await api(`/api/runs/${runId}`)) }; renderHeader(); } catch { /* keep */ }
      refresh();
    } else renderHeader(); // tick the duration / ETA
  }, 3000);
  disposers.push(() => clearInterval(poll));

  // ------------------------------------------------------------ first paint
  renderHeader();
  renderConfig();
  try {
    await fetchMetrics();
  } catch (err) {
    $("#curves-empty").innerHTML = errorBox(errorMessage(err));
  }
  renderStats();
  drawCurves();
  await initGrids();
  drawRisk();
  fillOtherPicker();
  const onResize = () => { for (const d of el.querySelectorAll(".js-plotly-plot")) Plotly.Plots.resize(d); };
  window.addEventListener("resize", onResize);
  disposers.push(() => window.removeEventListener("resize", onResize));

  return () => {
    S.disposed = true;
    for (const d of disposers) { try { d(); } catch { /* ignore */ } }
    if (plotlyReady()) for (const d of el.querySelectorAll(".js-plotly-plot")) Plotly.purge(d);
  };
}
