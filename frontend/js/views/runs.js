// Runs view (#/runs): filterable table of runs, live via SSE, bulk compare.
import { api, errorMessage, getSchema } from "../api.js";
import { onRun, onRunDeleted } from "../sse.js";
import {
  esc, fmtDuration, fmtNum, fmtPct, fmtSteps, runElapsed, runProgress, statusBadge,
  STATUSES, toast, errorBox, emptyState, debounce, throttle,
} from "../util.js";

const FALLBACK_TASKS = ["reach", "push", "slide", "pick_and_place", "reach_2d", "reach_obstacle", "reach_obstacle_2d"];
const FALLBACK_CRITICS = ["nn", "mc_dropout", "ensemble", "concrete_dropout"];
const DROPOUT_CRITICS = new Set(["mc_dropout", "concrete_dropout"]);
const PAGE_SIZES = [50, 100, 200, 500];
const FILTER_KEYS = ["status", "task", "critic", "tag", "sweep"];

export const timings = { lastRenderMs: null, rows: 0 };

// [sort key, header, class, title]; sorting reorders the rows of the page shown
const SORTS = [
  ["id", "Run", "", ""], ["status", "Status", "", ""], ["progress", "Progress", "", ""], ["task", "Task", "", ""],
  ["critic", "Critic", "", ""], ["dropout", "Dropout", "num", ""], ["goal_selection", "Goal sel.", "", ""],
  ["seed", "Seed", "num", ""], ["success", "Test succ.", "num", "Latest test success rate"], ["duration", "Duration", "num", ""],
  [null, '<span class="sr-only">Actions</span>', "", ""],
];
function sortValue(run, key) {
  const c = run.config || {};
  switch (key) {
    case "id": return run.id;
    case "status": return STATUSES.indexOf(run.status);
    case "progress": return runProgress(run).frac;
    case "success": return run.latest_test_success ?? -1;
    case "duration": return runElapsed(run) ?? -1;
    case "task": case "critic": case "goal_selection": return String(c[key] ?? "");
    default: return c[key] ?? -Infinity;
  }
}

function cellsHtml(run, checked) {
  const cfg = run.config || {};
  const { frac, eta, done, total } = runProgress(run);
  const pct = Math.round(frac * 100);
  const el = runElapsed(run);
  const live = run.status === "running";
  const dropoutRelevant = DROPOUT_CRITICS.has(cfg.critic);
  const tags = (run.tags || []).map((t) => `<span class="tag">${esc(t)}</span>`).join("");
  const canCancel = run.status === "queued" || run.status === "running";
  const canRetry = run.status === "failed" || run.status === "cancelled";
  const canDelete = run.status !== "running" || run.cancel_requested;
  const etaText = live ? (eta !== null ? `ETA ${fmtDuration(eta)}` : "starting…") : run.status === "queued" ? "waiting" : "";
  const title = run.error ? ` title="${esc(run.error)}"` : "";
  return `<td class="col-check"><input type="checkbox" class="row-check" aria-label="Select run ${run.id}"${checked ? " checked" : ""}></td>
<td class="col-id"><a href="#/runs/${run.id}" class="run-link">#${run.id}</a><div class="run-name" title="${esc(run.name || "")}">${esc(run.name || "")}${tags ? ` ${tags}` : ""}</div></td>
<td class="col-status"${title}>${statusBadge(run.status)}${run.cancel_requested && run.status === "running" ? '<span class="muted small"> cancelling…</span>' : ""}${run.attempts > 1 ? `<span class="muted small" title="attempts"> ×${run.attempts}</span>` : ""}</td>
<td class="col-progress"><div class="progress" role="progressbar" aria-valuemin="0" aria-valuemax="100" aria-valuenow="${pct}" aria-label="Progress of run ${run.id}"><div class="progress-bar status-${esc(run.status)}" style="width:${pct}%"></div></div><div class="progress-text"><span>${fmtSteps(done)} / ${fmtSteps(total)}</span><span class="eta">${etaText}</span></div></td>
<td>${esc(cfg.task ?? "–")}</td>
<td>${esc(cfg.critic ?? "–")}</td>
<td class="num${dropoutRelevant ? "" : " dim"}">${cfg.dropout === undefined ? "–" : fmtNum(cfg.dropout)}</td>
<td>${esc(cfg.goal_selection ?? "–")}</td>
<td class="num">${cfg.seed ?? "–"}</td>
<td class="num col-success">${fmtPct(run.latest_test_success)}</td>
<td class="num">${fmtDuration(el)}</td>
<td class="col-actions">${canCancel ? `<button type="button" class="btn btn-sm" data-act="cancel" aria-label="Cancel run ${run.id}">Cancel</button>` : ""}${canRetry ? `<button type="button" class="btn btn-sm" data-act="retry" aria-label="Retry run ${run.id}">Retry</button>` : ""}${canDelete ? `<button type="button" class="btn btn-sm btn-danger-ghost" data-act="delete" aria-label="Delete run ${run.id}">Delete</button>` : ""}</td>`;
}

function rowHtml(run, checked) {
  return `<tr data-id="${run.id}" data-status="${esc(run.status)}"${checked ? ' class="selected"' : ""}>${cellsHtml(run, checked)}</tr>`;
}

function options(values, selected, allLabel) {
  return `<option value="">${esc(allLabel)}</option>` +
    values.map((v) => `<option value="${esc(v.value ?? v)}"${String(v.value ?? v) === String(selected ?? "") ? " selected" : ""}>${esc(v.label ?? v)}</option>`).join("");
}

export async function mount(el, ctx) {
  const q = ctx.query;
  const state = {
    filters: Object.fromEntries(FILTER_KEYS.map((k) => [k, q.get(k) || ""])),
    limit: PAGE_SIZES.includes(Number(q.get("limit"))) ? Number(q.get("limit")) : 100,
    offset: Math.max(0, Number(q.get("offset")) || 0),
    runs: new Map(),
    order: [],
    total: 0,
    selected: new Set((q.get("selected") || "").split(",").filter(Boolean).map(Number)),
    loading: false,
    sort: { key: "id", dir: -1 },
  };
  const disposers = [];
  let abort = null;
  const pending = new Map(); // run id -> latest SSE run object not yet shown
  let raf = 0;

  el.innerHTML = `
  <div class="page-head">
    <div><h1>Runs</h1><p class="muted" id="runs-summary" aria-live="polite"></p></div>
    <div class="page-actions"><span class="muted small" id="sel-count"></span><button type="button" class="btn" id="compare-btn" disabled title="Tick runs in the table first">Compare selected</button><a class="btn btn-primary" href="#/new">+ New run / sweep</a></div>
  </div>
  <form class="filters card" id="filters" role="search" aria-label="Filter runs">
    <label>Status<select name="status">${options(STATUSES, state.filters.status, "any")}</select></label>
    <label>Task<select name="task">${options(FALLBACK_TASKS, state.filters.task, "any")}</select></label>
    <label>Critic<select name="critic">${options(FALLBACK_CRITICS, state.filters.critic, "any")}</select></label>
    <label>Tag<input name="tag" type="search" value="${esc(state.filters.tag)}" placeholder="tag" size="10"></label>
    <label>Sweep<select name="sweep">${options(state.filters.sweep ? [{ value: state.filters.sweep, label: `#${state.filters.sweep}` }] : [], state.filters.sweep, "any")}</select></label>
    <label>Per page<select name="limit">${PAGE_SIZES.map((n) => `<option${n === state.limit ? " selected" : ""}>${n}</option>`).join("")}</select></label>
    <button type="button" class="btn btn-ghost" id="clear-filters">Clear filters</button>
  </form>
  <div id="sweep-banner"></div>
  <div id="runs-body"><p class="loading">Loading runs…</p></div>`;

  const form = el.querySelector("#filters");
  const body = el.querySelector("#runs-body");
  const summary = el.querySelector("#runs-summary");
  const compareBtn = el.querySelector("#compare-btn");
  const selCount = el.querySelector("#sel-count");
  const banner = el.querySelector("#sweep-banner");

  // a sweep filter shows the sweep: its grid, status counts and sweep-wide actions
  let sweepRunIds = [];
  async function loadSweep() {
    const sid = state.filters.sweep;
    if (!sid) { banner.innerHTML = ""; return; }
    try {
      const sw = await api(`/api/sweeps/${encodeURIComponent(sid)}`);
      if (state.filters.sweep !== sid) return;
      sweepRunIds = (sw.runs || []).map((r) => r.id);
      const counts = sw.counts || {};
      const grid = Object.entries(sw.grid || {}).map(([k, v]) => `<code>${esc(k)}</code> ${esc((v || []).join(", "))}`).join(" · ");
      const active = (counts.queued || 0) + (counts.running || 0);
      banner.innerHTML = `<div class="card card-pad sweep-banner">
        <div><h2>Sweep #${esc(sw.id)}${sw.name ? ` · ${esc(sw.name)}` : ""}</h2>
          <div class="muted small">${grid || "no grid"} · ${sw.total ?? sweepRunIds.length} runs${STATUSES.filter((x) => counts[x]).map((x) => ` · <span class="count count-${x}">${counts[x]} ${x}</span>`).join("")}</div></div>
        <div class="page-actions">
          <a class="btn btn-sm" href="#/compare?sweep=${esc(sw.id)}">Compare all</a>
          <a class="btn btn-sm" href="/api/sweeps/${esc(sw.id)}/metrics.csv" download>CSV</a>
          ${active ? `<button type="button" class="btn btn-sm" data-sweep-act="cancel">Cancel sweep</button>` : ""}
          ${active ? "" : `<button type="button" class="btn btn-sm btn-danger-ghost" data-sweep-act="delete">Delete sweep</button>`}
        </div></div>`;
    } catch (err) {
      banner.innerHTML = err.status === 404 ? `<div class="notice">Sweep #${esc(sid)} does not exist (any more).</div>` : "";
    }
  }
  banner.addEventListener("click", async (e) => {
    const b = e.target.closest("button[data-sweep-act]");
    if (!b) return;
    const sid = state.filters.sweep;
    const act = b.dataset.sweepAct;
    if (act === "delete" && !confirm(`Delete sweep #${sid} and all its runs?`)) return;
    b.disabled = true;
    try {
      if (act === "cancel") { await api(`/api/sweeps/${sid}/cancel`, { method: "POST" }); toast(`Cancel requested for sweep #${sid}`, "ok"); }
      else { await api(`/api/sweeps/${sid}`, { method: "DELETE" }); toast(`Sweep #${sid} deleted`, "ok"); state.filters.sweep = ""; form.elements.sweep.value = ""; syncQuery(); }
      load();
    } catch (err) {
      toast(`${act} sweep #${sid}: ${errorMessage(err)}`, "error", 8000);
      b.disabled = false;
    }
  });

  // enums from the schema (keeps the filter lists in step with worker/config.py)
  getSchema().then((schema) => {
    const props = (schema && schema.properties) || {};
    const fill = (name, vals) => {
      const sel = form.elements[name];
      if (sel && Array.isArray(vals)) sel.innerHTML = options(vals, state.filters[name], "any");
    };
    fill("task", props.task?.enum);
    fill("critic", props.critic?.enum);
  }).catch(() => { /* fall back to the built-in lists */ });

  api("/api/sweeps").then((data) => {
    const list = Array.isArray(data) ? data : data?.sweeps || [];
    const vals = list.map((s) => ({ value: s.id, label: `#${s.id}${s.name ? ` ${s.name}` : ""}` }));
    form.elements.sweep.innerHTML = options(vals, state.filters.sweep, "any");
  }).catch(() => { /* sweep filter keeps its current value */ });

  function syncQuery() {
    const qs = new URLSearchParams();
    for (const k of FILTER_KEYS) if (state.filters[k]) qs.set(k, state.filters[k]);
    if (state.limit !== 100) qs.set("limit", state.limit);
    if (state.offset) qs.set("offset", state.offset);
    ctx.replaceQuery(qs);
  }

  function updateSelectionUi() {
    const n = state.selected.size;
    compareBtn.disabled = n === 0;
    compareBtn.textContent = n ? `Compare ${n} run${n > 1 ? "s" : ""}` : "Compare selected";
    selCount.innerHTML = n ? `${n} selected · <button type="button" class="linklike" id="clear-sel">clear</button>` : "";
    const all = body.querySelector("#check-all");
    if (all) {
      const ids = state.order;
      const k = ids.filter((id) => state.selected.has(id)).length;
      all.checked = ids.length > 0 && k === ids.length;
      all.indeterminate = k > 0 && k < ids.length;
    }
  }

  function matches(run) {
    const f = state.filters;
    const cfg = run.config || {};
    if (f.status && run.status !== f.status) return false;
    if (f.task && cfg.task !== f.task) return false;
    if (f.critic && cfg.critic !== f.critic) return false;
    if (f.tag && !(run.tags || []).includes(f.tag)) return false;
    if (f.sweep && String(run.sweep_id) !== String(f.sweep)) return false;
    return true;
  }

  function renderSummary() {
    const counts = {};
    for (const r of state.runs.values()) counts[r.status] = (counts[r.status] || 0) + 1;
    const parts = STATUSES.filter((s) => counts[s]).map((s) => `<span class="count count-${s}">${counts[s]} ${s}</span>`);
    const from = state.total ? state.offset + 1 : 0;
    const to = state.offset + state.order.length;
    summary.innerHTML = `${state.total ? `${from}–${to} of ${state.total} runs` : "No runs"}${parts.length ? ` · ${parts.join(" · ")}` : ""}`;
  }

  function applySort() {
    const { key, dir } = state.sort;
    state.order.sort((a, b) => {
      const va = sortValue(state.runs.get(a), key), vb = sortValue(state.runs.get(b), key);
      const c = typeof va === "string" ? va.localeCompare(vb) : va - vb;
      return c * dir || (b - a);
    });
  }
  function onSort(key) {
    state.sort = state.sort.key === key ? { key, dir: -state.sort.dir } : { key, dir: key === "id" || key === "success" || key === "progress" || key === "duration" ? -1 : 1 };
    renderTable();
  }

  function renderTable() {
    const t0 = performance.now();
    const anyFilter = FILTER_KEYS.some((k) => state.filters[k]);
    if (state.order.length === 0) {
      body.innerHTML = anyFilter
        ? emptyState("No runs match these filters", `<p>Change or <button type="button" class="linklike" id="empty-clear">clear the filters</button>, or <a href="#/new">launch a new run</a>.</p>`)
        : emptyState("No runs yet", `<p>Launch a run or a sweep from <a href="#/new">New run / sweep</a> — the <em>Tiny smoke test</em> preset finishes in under a minute on <code>reach_2d</code>.</p>
           <p class="muted">From a terminal: <code>ugarl serve</code> starts the API with a worker; runs queued here are trained by <code>ugarl worker</code> processes.</p>`);
      const b = body.querySelector("#empty-clear");
      if (b) b.onclick = clearFilters;
      renderSummary();
      updateSelectionUi();
      return;
    }
    applySort();
    let rows = "";
    for (const id of state.order) rows += rowHtml(state.runs.get(id), state.selected.has(id));
    const pages = state.total > state.limit;
    body.innerHTML = `<div class="table-wrap card"><table class="runs-table" aria-label="Runs">
      <thead><tr>
        <th class="col-check"><input type="checkbox" id="check-all" aria-label="Select all runs on this page"></th>
        ${SORTS.map(([key, label, cls, title]) => `<th class="${cls}${key ? " sortable" : ""}"${key ? ` data-sort="${key}" aria-sort="${state.sort.key === key ? (state.sort.dir > 0 ? "ascending" : "descending") : "none"}" tabindex="0"` : ""}${title ? ` title="${title}"` : ""}>${label}${state.sort.key === key ? `<span class="sort-ind" aria-hidden="true">${state.sort.dir > 0 ? " ▲" : " ▼"}</span>` : ""}</th>`).join("")}
      </tr></thead><tbody>${rows}</tbody></table></div>
      ${pages ? `<nav class="pager" aria-label="Pages"><button type="button" class="btn btn-sm" id="prev"${state.offset === 0 ? " disabled" : ""}>← Newer</button><span class="muted">${state.offset + 1}–${state.offset + state.order.length} of ${state.total}</span><button type="button" class="btn btn-sm" id="next"${state.offset + state.limit >= state.total ? " disabled" : ""}>Older →</button></nav>` : ""}`;
    timings.lastRenderMs = performance.now() - t0;
    timings.rows = state.order.length;
    body.dataset.renderMs = timings.lastRenderMs.toFixed(1);
    renderSummary();
    updateSelectionUi();
  }

  async function load() {
    loadSweep();
    if (abort) abort.abort();
    abort = new AbortController();
    const f = state.filters;
    state.loading = true;
    try {
      const data = await api("/api/runs", {
        query: { status: f.status, task: f.task, critic: f.critic, tag: f.tag, sweep_id: f.sweep, limit: state.limit, offset: state.offset },
        signal: abort.signal,
      });
      const list = data?.runs || [];
      state.runs = new Map(list.map((r) => [r.id, r]));
      state.order = list.map((r) => r.id);
      state.total = Number.isFinite(data?.total) ? data.total : list.length;
      renderTable();
      // events that arrived while loading are at least as new as the page
      if (pending.size && !raf) raf = requestAnimationFrame(flush);
    } catch (err) {
      if (err.name === "AbortError") return;
      body.innerHTML = errorBox(errorMessage(err), `<button type="button" class="btn btn-sm" id="retry-load">Try again</button>`);
      const b = body.querySelector("#retry-load");
      if (b) b.onclick = load;
    } finally {
      state.loading = false;
    }
  }

  function clearFilters() {
    for (const k of FILTER_KEYS) { state.filters[k] = ""; if (form.elements[k]) form.elements[k].value = ""; }
    state.offset = 0;
    syncQuery();
    load();
  }

  const onFilterChange = () => {
    for (const k of FILTER_KEYS) state.filters[k] = (form.elements[k].value || "").trim();
    state.limit = Number(form.elements.limit.value) || 100;
    state.offset = 0;
    syncQuery();
    load();
  };
  form.addEventListener("change", (e) => { if (e.target.name !== "tag") onFilterChange(); });
  const tagInput = debounce(onFilterChange, 350);
  form.elements.tag.addEventListener("input", tagInput);
  form.addEventListener("submit", (e) => { e.preventDefault(); onFilterChange(); });
  el.querySelector("#clear-filters").addEventListener("click", clearFilters);
  compareBtn.addEventListener("click", () => {
    const ids = [...state.selected].sort((a, b) => a - b);
    if (ids.length) location.hash = `#/compare?runs=${ids.join(",")}`;
  });
  selCount.addEventListener("click", (e) => {
    if (e.target.id === "clear-sel") {
      state.selected.clear();
      for (const cb of body.querySelectorAll(".row-check")) { cb.checked = false; cb.closest("tr").classList.remove("selected"); }
      updateSelectionUi();
    }
  });

  // rows are rewritten only when what they show changed (heartbeats touch fields
  // the table does not show; rewriting would replace a button under the pointer)
  const shown = new WeakMap();
  function updateRow(run) {
    const tr = body.querySelector(`tr[data-id="${run.id}"]`);
    if (!tr) return;
    const html = cellsHtml(run, state.selected.has(run.id));
    if (shown.get(tr) === html) return;
    shown.set(tr, html);
    tr.dataset.status = run.status;
    tr.innerHTML = html;
  }

  async function act(id, action, btn) {
    const run = state.runs.get(id);
    if (action === "delete") {
      const msg = run && run.status === "running" ? `Run #${id} is running. Delete it anyway?` : `Delete run #${id} and all its metrics?`;
      if (!confirm(msg)) return;
    }
    btn.disabled = true;
    try {
      if (action === "delete") {
        await api(`/api/runs/${id}`, { method: "DELETE" });
        dropRow(id);
        toast(`Run #${id} deleted`, "ok");
      } else {
        const res = await api(`/api/runs/${id}/${action}`, { method: "POST" });
        const updated = res && res.id !== undefined ? res : res?.run;
        if (updated && state.runs.has(id)) { state.runs.set(id, { ...state.runs.get(id), ...updated }); updateRow(state.runs.get(id)); }
        toast(action === "cancel" ? `Cancel requested for run #${id}` : `Run #${id} queued again`, "ok");
      }
    } catch (err) {
      toast(`${action} #${id}: ${errorMessage(err)}`, "error", 8000);
      btn.disabled = false;
    }
  }

  body.addEventListener("keydown", (e) => {
    const th = e.target.closest("th[data-sort]");
    if (th && (e.key === "Enter" || e.key === " ")) { e.preventDefault(); onSort(th.dataset.sort); }
  });
  body.addEventListener("click", (e) => {
    const t = e.target;
    const th = t.closest("th[data-sort]");
    if (th) { onSort(th.dataset.sort); return; }
    if (t.id === "prev") { state.offset = Math.max(0, state.offset - state.limit); syncQuery(); load(); return; }
    if (t.id === "next") { state.offset += state.limit; syncQuery(); load(); return; }
    const btn = t.closest("button[data-act]");
    if (btn) {
      const id = Number(btn.closest("tr").dataset.id);
      act(id, btn.dataset.act, btn);
    }
  });
  body.addEventListener("change", (e) => {
    const t = e.target;
    if (t.id === "check-all") {
      for (const id of state.order) { if (t.checked) state.selected.add(id); else state.selected.delete(id); }
      for (const cb of body.querySelectorAll(".row-check")) { cb.checked = t.checked; cb.closest("tr").classList.toggle("selected", t.checked); }
      updateSelectionUi();
    } else if (t.classList.contains("row-check")) {
      const tr = t.closest("tr");
      const id = Number(tr.dataset.id);
      if (t.checked) state.selected.add(id); else state.selected.delete(id);
      tr.classList.toggle("selected", t.checked);
      updateSelectionUi();
    }
  });

  // live updates: patch rows in place; new matching runs appear on the first page
  const flush = () => {
    raf = 0;
    let inserted = "";
    const newIds = [];
    for (const run of pending.values()) {
      if (state.runs.has(run.id)) {
        const merged = { ...state.runs.get(run.id), ...run };
        state.runs.set(run.id, merged);
        updateRow(merged);
      } else if (state.offset === 0 && matches(run)) {
        state.runs.set(run.id, run);
        newIds.push(run.id);
        state.total += 1;
      }
    }
    pending.clear();
    if (newIds.length) {
      newIds.sort((a, b) => b - a);
      state.order = [...newIds, ...state.order];
      const tbody = body.querySelector("tbody");
      if (!tbody) { renderTable(); return; }
      for (const id of newIds) inserted += rowHtml(state.runs.get(id), false);
      tbody.insertAdjacentHTML("afterbegin", inserted);
      updateSelectionUi();
    }
    renderSummary();
  };
  function dropRow(id) {
    if (!state.runs.has(id)) return;
    state.runs.delete(id);
    state.order = state.order.filter((x) => x !== id);
    state.selected.delete(id);
    state.total = Math.max(0, state.total - 1);
    const tr = body.querySelector(`tr[data-id="${id}"]`);
    if (tr) tr.remove();
    if (!state.order.length) renderTable(); else { renderSummary(); updateSelectionUi(); }
  }
  disposers.push(onRunDeleted((id) => { pending.delete(id); dropRow(id); }));
  const sweepRefresh = throttle(loadSweep, 2000);
  disposers.push(sweepRefresh.cancel);
  disposers.push(onRun((run) => {
    if (state.filters.sweep && String(run.sweep_id) === String(state.filters.sweep)) sweepRefresh();
    pending.set(run.id, run);
    if (!raf && !state.loading) raf = requestAnimationFrame(flush);
  }));

  // running rows: tick durations and ETAs
  const tick = setInterval(() => {
    for (const tr of body.querySelectorAll('tr[data-status="running"]')) {
      const run = state.runs.get(Number(tr.dataset.id));
      if (run) updateRow(run);
    }
  }, 2000);
  disposers.push(() => clearInterval(tick));

  await load();

  return () => {
    if (abort) abort.abort();
    if (raf) cancelAnimationFrame(raf);
    for (const d of disposers) d();
  };
}
