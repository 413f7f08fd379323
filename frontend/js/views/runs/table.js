// The runs table: one HTML string for the page of runs, rows patched in place.
import { allStatuses, canCancel, canRetry } from "../../contract.js";
import { attr, html, raw, when } from "../../html.js";
import {
  fmtDuration,
  fmtNum,
  fmtPct,
  fmtSteps,
  runElapsed,
  runProgress,
  statusBadge,
} from "../../util.js";

const DROPOUT_CRITICS = new Set(["mc_dropout", "concrete_dropout"]);
const DESCENDING_FIRST = new Set(["id", "success", "progress", "duration"]);

// [sort key, header, class, title]; sorting reorders the rows of the page shown
const SORTS = [
  ["id", "Run", "", ""],
  ["status", "Status", "", ""],
  ["progress", "Progress", "", ""],
  ["task", "Task", "", ""],
  ["critic", "Critic", "", ""],
  ["dropout", "Dropout", "num", ""],
  ["goal_selection", "Goal sel.", "", ""],
  ["seed", "Seed", "num", ""],
  ["success", "Test succ.", "num", "Latest test success rate"],
  ["duration", "Duration", "num", ""],
  [null, raw('<span class="sr-only">Actions</span>'), "", ""],
];

function sortValue(run, key) {
  const c = run.config || {};
  switch (key) {
    case "id":
      return run.id;
    case "status":
      return allStatuses().indexOf(run.status);
    case "progress":
      return runProgress(run).frac;
    case "success":
      return run.latest_test_success ?? -1;
    case "duration":
      return runElapsed(run) ?? -1;
    case "task":
    case "critic":
    case "goal_selection":
      return String(c[key] ?? "");
    default:
      return c[key] ?? -Infinity;
  }
}

/** Row ids of `runs` in the order of `sort` (ties: newest first). */
export function sortedIds(order, runs, { key, dir }) {
  return [...order].sort((a, b) => {
    const va = sortValue(runs.get(a), key);
    const vb = sortValue(runs.get(b), key);
    const c = typeof va === "string" ? va.localeCompare(vb) : va - vb;
    return c * dir || b - a;
  });
}

/** The next sort after a click on `key`'s header. */
export function nextSort(sort, key) {
  if (sort.key === key) return { key, dir: -sort.dir };
  return { key, dir: DESCENDING_FIRST.has(key) ? -1 : 1 };
}

const CANCELLING = html`<span class="muted small"> cancelling…</span>`;

function statusCell(run) {
  return html`<td class="col-status"${attr("title", run.error || null)}>
    ${raw(statusBadge(run.status))}
    ${when(run.cancel_requested && run.status === "running", () => CANCELLING)}
    ${when(run.attempts > 1, () => html`<span class="muted small" title="attempts"> ×${run.attempts}</span>`)}
  </td>`;
}

function progressCell(run) {
  const { frac, eta, done, total } = runProgress(run);
  const pct = Math.round(frac * 100);
  let etaText = run.status === "queued" ? "waiting" : "";
  if (run.status === "running") etaText = eta !== null ? `ETA ${fmtDuration(eta)}` : "starting…";
  return html`<td class="col-progress">
    <div class="progress" role="progressbar" aria-valuemin="0" aria-valuemax="100"
      aria-valuenow="${pct}" aria-label="Progress of run ${run.id}">
      <div class="progress-bar status-${run.status}" style="width:${pct}%"></div></div>
    <div class="progress-text"><span>${fmtSteps(done)} / ${fmtSteps(total)}</span>
      <span class="eta">${etaText}</span></div>
  </td>`;
}

function actionButton(run, act, label, cls = "") {
  return html`<button type="button" class="btn btn-sm${cls}" data-act="${act}"
    aria-label="${label} run ${run.id}">${label}</button>`;
}

function actionsCell(run) {
  const canDelete = run.status !== "running" || run.cancel_requested;
  return html`<td class="col-actions">
    ${when(canCancel(run.status), () => actionButton(run, "cancel", "Cancel"))}
    ${when(canRetry(run.status), () => actionButton(run, "retry", "Retry"))}
    ${when(canDelete, () => actionButton(run, "delete", "Delete", " btn-danger-ghost"))}
  </td>`;
}

/** The cells of one row (compared as a string to skip unchanged rows). */
export function cellsHtml(run, checked) {
  const cfg = run.config || {};
  const tags = (run.tags || []).map((t) => html`<span class="tag">${t}</span>`);
  const dim = DROPOUT_CRITICS.has(cfg.critic) ? "" : " dim";
  return html`<td class="col-check"><input type="checkbox" class="row-check"
      aria-label="Select run ${run.id}"${attr("checked", checked)}></td>
    <td class="col-id"><a href="#/runs/${run.id}" class="run-link">#${run.id}</a>
      <div class="run-name" title="${run.name || ""}">${run.name || ""}${tags.length ? html` ${tags}` : ""}</div></td>
    ${statusCell(run)}
    ${progressCell(run)}
    <td>${cfg.task ?? "–"}</td>
    <td>${cfg.critic ?? "–"}</td>
    <td class="num${dim}">${cfg.dropout === undefined ? "–" : fmtNum(cfg.dropout)}</td>
    <td>${cfg.goal_selection ?? "–"}</td>
    <td class="num">${cfg.seed ?? "–"}</td>
    <td class="num col-success">${fmtPct(run.latest_test_success)}</td>
    <td class="num">${fmtDuration(runElapsed(run))}</td>
    ${actionsCell(run)}`.text;
}

export function rowHtml(run, checked) {
  return html`<tr data-id="${run.id}" data-status="${run.status}"${raw(checked ? ' class="selected"' : "")}>
    ${raw(cellsHtml(run, checked))}</tr>`.text;
}

function headerCell([key, label, cls, title], sort) {
  if (!key) return html`<th class="${cls}">${label}</th>`;
  const on = sort.key === key;
  const aria = on ? (sort.dir > 0 ? "ascending" : "descending") : "none";
  const ind = html`<span class="sort-ind" aria-hidden="true">${sort.dir > 0 ? " ▲" : " ▼"}</span>`;
  return html`<th class="${cls} sortable" data-sort="${key}" aria-sort="${aria}" tabindex="0"
    ${attr("title", title || null)}>${label}${when(on, () => ind)}</th>`;
}

function pager({ offset, limit, total, shown }) {
  if (total <= limit) return "";
  return html`<nav class="pager" aria-label="Pages">
    <button type="button" class="btn btn-sm" id="prev"${attr("disabled", offset === 0)}>← Newer</button>
    <span class="muted">${offset + 1}–${offset + shown} of ${total}</span>
    <button type="button" class="btn btn-sm" id="next"${attr("disabled", offset + limit >= total)}>Older →</button>
  </nav>`;
}

/** The whole table for the rows in `order`. */
export function tableHtml(state) {
  let rows = "";
  for (const id of state.order) rows += rowHtml(state.runs.get(id), state.selected.has(id));
  return html`<div class="table-wrap card"><table class="runs-table" aria-label="Runs">
    <thead><tr>
      <th class="col-check"><input type="checkbox" id="check-all" aria-label="Select all runs on this page"></th>
      ${SORTS.map((col) => headerCell(col, state.sort))}
    </tr></thead><tbody>${raw(rows)}</tbody></table></div>
    ${pager({ ...state, shown: state.order.length })}`;
}
