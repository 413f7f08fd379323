// The two tables of the compare view: each group's last point, and the runs compared.
import { html, raw } from "../../html.js";
import { fmtNum, fmtPct, statusBadge } from "../../util.js";
import { colorKey, RATE, taskOf } from "./plot.js";

function lastPoint(arr) {
  for (let i = (arr || []).length - 1; i >= 0; i--)
    if (arr[i] !== null && arr[i] !== undefined) return [arr[i], i];
  return [null, -1];
}

function groupRow(g, { fmt, band, colors }) {
  const [m, i] = lastPoint(g.mean);
  let spread = "–";
  if (i >= 0) {
    spread =
      band === "std"
        ? `± ${fmt(g.std?.[i] ?? null)}`
        : `${fmt(g.ci_low?.[i] ?? null)} – ${fmt(g.ci_high?.[i] ?? null)}`;
  }
  const n = i >= 0 ? (g.n?.[i] ?? (g.runs || []).length) : "–";
  const runs = (g.runs || []).map((r, k) => html`${k ? " " : ""}<a href="#/runs/${r}">#${r}</a>`);
  return html`<tr><td><span class="swatch" style="background:${colors.get(colorKey(g))}"></span>${g.label}</td>
    <td>${taskOf(g)}</td><td class="num">${n}</td><td class="num"><strong>${fmt(m)}</strong></td>
    <td class="num">${spread}</td><td class="num">${i >= 0 ? fmtNum(g.env_steps[i]) : "–"}</td><td>${runs}</td></tr>`;
}

/** The groups summary: the API's last point of each curve. */
export function groupsTableHtml(groups, { metric, band, colors }) {
  const fmt = RATE.has(metric)
    ? (v) => (v === null ? "–" : `${(v * 100).toFixed(1)}%`)
    : (v) => fmtNum(v);
  return html`<div class="table-wrap"><table class="groups-table"><thead><tr><th>Group</th><th>Task</th>
    <th class="num">Seeds (n)</th><th class="num">Final mean</th>
    <th class="num">${band === "std" ? "± std" : "95% CI"}</th>
    <th class="num">at env steps</th><th>Runs</th></tr></thead>
    <tbody>${groups.map((g) => groupRow(g, { fmt, band, colors }))}</tbody></table></div>`;
}

function runRow(id, r) {
  if (!r) return html`<tr><td>#${id}</td><td colspan="6" class="muted">not found</td></tr>`;
  const c = r.config || {};
  return html`<tr><td><a href="#/runs/${id}">#${id}</a></td><td>${raw(statusBadge(r.status))}</td>
    <td>${c.task}</td><td>${c.critic}</td><td class="num">${fmtNum(c.dropout)}</td><td>${c.goal_selection}</td>
    <td class="num">${c.seed ?? "–"}</td><td class="num">${fmtPct(r.latest_test_success)}</td></tr>`;
}

export function runsTableHtml(ids, runs) {
  return html`<div class="table-wrap"><table class="groups-table"><thead><tr><th>Run</th><th>Status</th>
    <th>Task</th><th>Critic</th><th class="num">Dropout</th><th>Goal sel.</th><th class="num">Seed</th>
    <th class="num">Test succ.</th></tr></thead>
    <tbody>${ids.map((id) => runRow(id, runs.get(id)))}</tbody></table></div>`;
}
