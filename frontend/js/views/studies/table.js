// Table I: median training time per critic over the study's finished runs, next to the paper.
import { esc } from "../../util.js";

const fmt = (v, d = 3) => (v === null || v === undefined ? "–" : Number(v).toPrecision(d));

export function renderTable(el, fig) {
  const t = fig.table;
  el.innerHTML = `<table class="table study-table"><thead><tr><th>critic</th><th>seeds</th><th>median wall time (s)</th><th>ratio to first</th><th>paper (min)</th><th>paper ratio</th></tr></thead><tbody>
    ${t.rows.map((r) => `<tr data-critic="${esc(r.critic)}"><td>${esc(r.label)}</td><td>${r.seconds.length}</td><td class="num">${fmt(r.median_seconds)}</td><td class="num">${r.ratio === null ? "–" : `${fmt(r.ratio)}x`}</td><td class="num">${fmt(r.paper_minutes)}</td><td class="num">${r.paper_ratio === null ? "–" : `${fmt(r.paper_ratio)}x`}</td></tr>`).join("")}
    </tbody></table>${t.paper_note ? `<p class="muted">${esc(t.paper_note)}</p>` : ""}`;
}
