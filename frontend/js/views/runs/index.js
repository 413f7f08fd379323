// Runs view (#/runs): filterable table of runs, live via SSE, bulk compare.
// Components: filters.js (form), sweep-banner.js, table.js (rows); this file holds
// the store and the live updates.
import { api, errorMessage } from "../../api.js";
import { allStatuses } from "../../contract.js";
import { html, setHtml } from "../../html.js";
import { onRun, onRunDeleted } from "../../sse.js";
import { createStore } from "../../store.js";
import { emptyState, errorBox, toast } from "../../util.js";
import { clearFilters, FILTER_KEYS, filtersHtml, mountFilters, PAGE_SIZES } from "./filters.js";
import { mountSweepBanner } from "./sweep-banner.js";
import { cellsHtml, nextSort, rowHtml, sortedIds, tableHtml } from "./table.js";

function initialState(q) {
  const limit = Number(q.get("limit"));
  return {
    filters: Object.fromEntries(FILTER_KEYS.map((k) => [k, q.get(k) || ""])),
    limit: PAGE_SIZES.includes(limit) ? limit : 100,
    offset: Math.max(0, Number(q.get("offset")) || 0),
    runs: new Map(),
    order: [],
    total: 0,
    selected: new Set((q.get("selected") || "").split(",").filter(Boolean).map(Number)),
    loading: false,
    sort: { key: "id", dir: -1 },
  };
}

const SHELL = html`<div class="page-head">
    <div><h1>Runs</h1><p class="muted" id="runs-summary" aria-live="polite"></p></div>
    <div class="page-actions"><span class="muted small" id="sel-count"></span>
      <button type="button" class="btn" id="compare-btn" disabled
        title="Tick runs in the table first">Compare selected</button>
      <a class="btn btn-primary" href="#/new">+ New run / sweep</a></div>
  </div>`;

const NO_MATCH = () =>
  emptyState(
    "No runs match these filters",
    html`<p>Change or <button type="button" class="linklike" id="empty-clear">clear the filters</button>,
      or <a href="#/new">launch a new run</a>.</p>`.text,
  );
const NO_RUNS = () =>
  emptyState(
    "No runs yet",
    html`<p>Launch a run or a sweep from <a href="#/new">New run / sweep</a> — the <em>Tiny smoke test</em>
      preset finishes in under a minute on <code>reach_2d</code>.</p>
      <p class="muted">From a terminal: <code>ugarl serve</code> starts the API with a worker;
      runs queued here are trained by <code>ugarl worker</code> processes.</p>`.text,
  );

// The view's parts: `v` = {store, ctx, el, body, form, compareBtn, selCount, banner, live}.

function syncQuery({ store, ctx }) {
  const { filters, limit, offset } = store.get();
  const qs = new URLSearchParams();
  for (const k of FILTER_KEYS) if (filters[k]) qs.set(k, filters[k]);
  if (limit !== 100) qs.set("limit", limit);
  if (offset) qs.set("offset", offset);
  ctx.replaceQuery(qs);
}

function renderSelection({ store, body, compareBtn, selCount }) {
  const { selected, order } = store.get();
  const n = selected.size;
  compareBtn.disabled = n === 0;
  compareBtn.textContent = n ? `Compare ${n} run${n > 1 ? "s" : ""}` : "Compare selected";
  const clear = html`${n} selected · <button type="button" class="linklike" id="clear-sel">clear</button>`;
  setHtml(selCount, n ? clear : "");
  const all = body.querySelector("#check-all");
  if (all) {
    const k = order.filter((id) => selected.has(id)).length;
    all.checked = order.length > 0 && k === order.length;
    all.indeterminate = k > 0 && k < order.length;
  }
}

function renderSummary({ store, el }) {
  const { runs, total, offset, order } = store.get();
  const counts = {};
  for (const r of runs.values()) counts[r.status] = (counts[r.status] || 0) + 1;
  const parts = allStatuses()
    .filter((st) => counts[st])
    .map(
      (st, i) => html`${i ? " · " : ""}<span class="count count-${st}">${counts[st]} ${st}</span>`,
    );
  const range = total ? `${offset + 1}–${offset + order.length} of ${total} runs` : "No runs";
  setHtml(
    el.querySelector("#runs-summary"),
    html`${range}${parts.length ? html` · ${parts}` : ""}`,
  );
}

function renderTable(v) {
  const { store, body } = v;
  const state = store.get();
  if (state.order.length === 0) {
    const anyFilter = FILTER_KEYS.some((k) => state.filters[k]);
    body.innerHTML = anyFilter ? NO_MATCH() : NO_RUNS();
    const b = body.querySelector("#empty-clear");
    if (b) b.onclick = () => clearFilters(v.form, store);
  } else {
    store.set({ order: sortedIds(state.order, state.runs, state.sort) });
    body.innerHTML = tableHtml(store.get()).text;
  }
  renderSummary(v);
  renderSelection(v);
}

/** The page of runs for the store's filters (an older request in flight is aborted). */
async function load(v) {
  const { store, body } = v;
  v.banner.load();
  v.abort?.abort();
  v.abort = new AbortController();
  const { filters: f, limit, offset } = store.get();
  store.set({ loading: true });
  try {
    const query = {
      status: f.status,
      task: f.task,
      critic: f.critic,
      tag: f.tag,
      sweep_id: f.sweep,
    };
    const data = await api("/api/runs", {
      query: { ...query, limit, offset },
      signal: v.abort.signal,
    });
    const list = data?.runs || [];
    const total = Number.isFinite(data?.total) ? data.total : list.length;
    store.set({ runs: new Map(list.map((r) => [r.id, r])), order: list.map((r) => r.id), total });
    renderTable(v);
    v.live.flushSoon(); // events that arrived while loading are at least as new as the page
  } catch (err) {
    if (err.name === "AbortError") return;
    const retry = `<button type="button" class="btn btn-sm" id="retry-load">Try again</button>`;
    body.innerHTML = errorBox(errorMessage(err), retry);
    const b = body.querySelector("#retry-load");
    if (b) b.onclick = () => load(v);
  } finally {
    store.set({ loading: false });
  }
}

export async function mount(el, ctx) {
  const store = createStore(initialState(ctx.query));
  el.innerHTML = `${SHELL}${filtersHtml(store.get())}<div id="sweep-banner"></div>
    <div id="runs-body"><p class="loading">Loading runs…</p></div>`;
  const $ = (sel) => el.querySelector(sel);
  const v = { store, ctx, el, body: $("#runs-body"), form: $("#filters"), abort: null };
  v.compareBtn = $("#compare-btn");
  v.selCount = $("#sel-count");
  v.banner = mountSweepBanner($("#sweep-banner"), store, { reload: () => load(v) });
  mountFilters(v.form, store);
  store.subscribe(["filters", "limit", "offset"], () => {
    syncQuery(v);
    load(v);
  });
  const render = {
    renderTable: () => renderTable(v),
    renderSummary: () => renderSummary(v),
    renderSelection: () => renderSelection(v),
  };
  store.subscribe("sort", render.renderTable);
  store.subscribe("selected", render.renderSelection);
  const rows = mountRows(v.body, store, render);
  v.live = mountLive(v.body, store, rows, { ...render, banner: v.banner });
  mountSelection({ ...v, rows });

  await load(v);
  return () => {
    v.abort?.abort();
    v.banner.dispose();
    v.live.dispose();
  };
}

/** Row patches, row actions (cancel/retry/delete), sorting and paging clicks. */
function mountRows(body, store, { renderTable, renderSummary, renderSelection }) {
  const shown = new WeakMap();
  // rows are rewritten only when what they show changed (heartbeats touch fields
  // the table does not show; rewriting would replace a button under the pointer)
  function updateRow(run) {
    const tr = body.querySelector(`tr[data-id="${run.id}"]`);
    if (!tr) return;
    const markup = cellsHtml(run, store.get("selected").has(run.id));
    if (shown.get(tr) === markup) return;
    shown.set(tr, markup);
    tr.dataset.status = run.status;
    tr.innerHTML = markup;
  }
  function dropRow(id) {
    const { runs, order, selected, total } = store.get();
    if (!runs.has(id)) return;
    runs.delete(id);
    selected.delete(id);
    store.set({ order: order.filter((x) => x !== id), total: Math.max(0, total - 1) });
    body.querySelector(`tr[data-id="${id}"]`)?.remove();
    if (!store.get("order").length) renderTable();
    else {
      renderSummary();
      renderSelection();
    }
  }
  async function act(id, action, btn) {
    const runs = store.get("runs");
    const run = runs.get(id);
    if (action === "delete") {
      const running = run && run.status === "running";
      const msg = running
        ? `Run #${id} is running. Delete it anyway?`
        : `Delete run #${id} and all its metrics?`;
      if (!confirm(msg)) return;
    }
    btn.disabled = true;
    try {
      if (action === "delete") {
        await api(`/api/runs/${id}`, { method: "DELETE" });
        dropRow(id);
        toast(`Run #${id} deleted`, "ok");
        return;
      }
      const res = await api(`/api/runs/${id}/${action}`, { method: "POST" });
      const updated = res && res.id !== undefined ? res : res?.run;
      if (updated && runs.has(id)) {
        runs.set(id, { ...runs.get(id), ...updated });
        updateRow(runs.get(id));
      }
      toast(
        action === "cancel" ? `Cancel requested for run #${id}` : `Run #${id} queued again`,
        "ok",
      );
    } catch (err) {
      toast(`${action} #${id}: ${errorMessage(err)}`, "error", 8000);
      btn.disabled = false;
    }
  }
  const sortBy = (key) => store.set({ sort: nextSort(store.get("sort"), key) });
  body.addEventListener("keydown", (e) => {
    const th = e.target.closest("th[data-sort]");
    if (th && (e.key === "Enter" || e.key === " ")) {
      e.preventDefault();
      sortBy(th.dataset.sort);
    }
  });
  body.addEventListener("click", (e) => {
    const t = e.target;
    const th = t.closest("th[data-sort]");
    if (th) return sortBy(th.dataset.sort);
    const { offset, limit } = store.get();
    if (t.id === "prev") return store.set({ offset: Math.max(0, offset - limit) });
    if (t.id === "next") return store.set({ offset: offset + limit });
    const btn = t.closest("button[data-act]");
    if (btn) act(Number(btn.closest("tr").dataset.id), btn.dataset.act, btn);
  });
  return { updateRow, dropRow };
}

/** Check boxes, "Compare N runs", clearing the selection. */
function mountSelection({ body, compareBtn, selCount, store }) {
  const select = (ids, on) => {
    const selected = new Set(store.get("selected"));
    for (const id of ids) on ? selected.add(id) : selected.delete(id);
    store.set({ selected });
  };
  body.addEventListener("change", (e) => {
    const t = e.target;
    if (t.id === "check-all") {
      for (const cb of body.querySelectorAll(".row-check")) {
        cb.checked = t.checked;
        cb.closest("tr").classList.toggle("selected", t.checked);
      }
      select(store.get("order"), t.checked);
    } else if (t.classList.contains("row-check")) {
      const tr = t.closest("tr");
      tr.classList.toggle("selected", t.checked);
      select([Number(tr.dataset.id)], t.checked);
    }
  });
  compareBtn.addEventListener("click", () => {
    const ids = [...store.get("selected")].sort((a, b) => a - b);
    if (ids.length) location.hash = `#/compare?runs=${ids.join(",")}`;
  });
  selCount.addEventListener("click", (e) => {
    if (e.target.id !== "clear-sel") return;
    for (const cb of body.querySelectorAll(".row-check")) {
      cb.checked = false;
      cb.closest("tr").classList.remove("selected");
    }
    store.set({ selected: new Set() });
  });
}

/** SSE: rows patched in place, new matching runs on the first page, durations ticking. */
function mountLive(body, store, rows, { renderTable, renderSummary, renderSelection, banner }) {
  const pending = new Map(); // run id -> latest SSE run object not yet shown
  let raf = 0;
  const matches = (run) => {
    const f = store.get("filters");
    const cfg = run.config || {};
    if (f.status && run.status !== f.status) return false;
    if (f.task && cfg.task !== f.task) return false;
    if (f.critic && cfg.critic !== f.critic) return false;
    if (f.tag && !(run.tags || []).includes(f.tag)) return false;
    return !(f.sweep && String(run.sweep_id) !== String(f.sweep));
  };
  const flush = () => {
    raf = 0;
    const { runs, offset } = store.get();
    const newIds = [];
    for (const run of pending.values()) {
      if (runs.has(run.id)) {
        const merged = { ...runs.get(run.id), ...run };
        runs.set(run.id, merged);
        rows.updateRow(merged);
      } else if (offset === 0 && matches(run)) {
        runs.set(run.id, run);
        newIds.push(run.id);
      }
    }
    pending.clear();
    if (newIds.length) {
      newIds.sort((a, b) => b - a);
      const { order, total } = store.get();
      store.set({ order: [...newIds, ...order], total: total + newIds.length });
      const tbody = body.querySelector("tbody");
      if (!tbody) return renderTable();
      tbody.insertAdjacentHTML(
        "afterbegin",
        newIds.map((id) => rowHtml(runs.get(id), false)).join(""),
      );
      renderSelection();
    }
    renderSummary();
  };
  const flushSoon = () => {
    if (pending.size && !raf) raf = requestAnimationFrame(flush);
  };
  const offDeleted = onRunDeleted((id) => {
    pending.delete(id);
    rows.dropRow(id);
  });
  const offRun = onRun((run) => {
    const sweep = store.get("filters").sweep;
    if (sweep && String(run.sweep_id) === String(sweep)) banner.refresh();
    pending.set(run.id, run);
    if (!store.get("loading")) flushSoon();
  });
  // running rows: tick durations and ETAs
  const tick = setInterval(() => {
    for (const tr of body.querySelectorAll('tr[data-status="running"]')) {
      const run = store.get("runs").get(Number(tr.dataset.id));
      if (run) rows.updateRow(run);
    }
  }, 2000);
  return {
    flushSoon,
    dispose() {
      offDeleted();
      offRun();
      clearInterval(tick);
      if (raf) cancelAnimationFrame(raf);
    },
  };
}
