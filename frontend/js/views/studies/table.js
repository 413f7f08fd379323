// Table I: median training time per critic over the study's finished runs, next to the paper.
import { html, when } from "../../html.js";

const fmt = (v) => (v === null || v === undefined ? "–" : Number(v).toPrecision(3));
const times = (v) => (v === null ? "–" : `${fmt(v)}x`);

function rowHtml(r) {
  return html`<tr data-critic="${r.critic}"><td>${r.label}</td><td>${r.seconds.length}</td>
    <td class="num">${fmt(r.median_seconds)}</td><td class="num">${times(r.ratio)}</td>
    <td class="num">${fmt(r.paper_minutes)}</td><td class="num">${times(r.paper_ratio)}</td></tr>`;
}

export function tableHtml(fig) {
  const t = fig.table;
  return html`<table class="table study-table"><thead><tr><th>critic</th><th>seeds</th>
      <th>median wall time (s)</th><th>ratio to first</th><th>paper (min)</th><th>paper ratio</th>
    </tr></thead><tbody>${t.rows.map(rowHtml)}</tbody></table>
    ${when(t.paper_note, () => html`<p class="muted">${t.paper_note}</p>`)}`;
}
