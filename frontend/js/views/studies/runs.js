// Each run of a figure's long-budget panels (the report's "Each run" table): where its curve as
// drawn first reaches each level, its last tenth once finished, and the reading, all from the API.
import { html } from "../../html.js";

const steps = (v) => Number(v).toLocaleString("en");

function rowHtml(p, r) {
  const reached = Object.values(r.reached).map(
    (v) => html`<td class="num">${v === null ? r.unreached : steps(v)}</td>`,
  );
  const last = r.last_tenth === null ? "–" : Number(r.last_tenth).toPrecision(3);
  return html`<tr data-run="${r.run_id}" data-reading="${r.reading}"><td>${p.task}</td>
    <td>${r.line}</td><td class="num">${r.seed}</td><td><a href="#/runs/${r.run_id}">#${r.run_id}</a></td>
    <td class="num">${steps(r.steps)}</td>${reached}<td class="num">${last}</td><td>${r.reading}</td></tr>`;
}

export function runsHtml(fig) {
  const panels = (fig.panels || []).filter((p) => (p.runs || []).length);
  if (!panels.length) return "";
  const levels = Object.keys(panels[0].runs[0].reached);
  return html`<table class="table study-table study-runs-table"><thead><tr><th>task</th>
      <th>line</th><th>seed</th><th>run</th><th>steps so far</th>
      ${levels.map((l) => html`<th>to ${l}</th>`)}<th>last tenth</th><th>reading</th>
    </tr></thead><tbody>${panels.flatMap((p) => p.runs.map((r) => rowHtml(p, r)))}</tbody></table>
    <p class="muted">Each run of the panels at long budgets: the step at which its curve as drawn
      first reaches each level and, once finished, its mean over the last tenth of the budget.</p>`;
}
