// Claims: the sentence, the rule fixed before the runs, per pair the estimate with its 95% CI
// over seeds, and the verdict (never "holds" on an interval touching the reference).
import { html, setHtml, when } from "../../html.js";

const fmt = (v) => (v === null || v === undefined ? "–" : Number(v).toPrecision(3));

export function verdictBadge(v) {
  return html`<span class="verdict verdict-${v}" data-verdict="${v}">${v}</span>`;
}

/** The summary table of every claim of the study. */
export function verdictsHtml(r) {
  const rows = r.claims.map(
    (c) => html`<tr data-claim="${c.id}">
      <td><a href="#/studies/${r.name}" data-jump="fig-${c.figure}">${c.text}</a></td>
      <td>${c.figure}</td><td>${verdictBadge(c.verdict)}</td><td><code>${c.statistic}</code></td>
    </tr>`,
  );
  return html`<h2>Claims</h2><table class="table study-verdicts"><thead><tr><th>claim</th>
    <th>figure</th><th>verdict</th><th>statistic</th></tr></thead><tbody>${rows}</tbody></table>`;
}

function pairRow(c, p) {
  const ci = p.low === null ? "–" : `[${fmt(p.low)}, ${fmt(p.high)}]`;
  return html`<tr><td>${p.select}</td><td>${p.baseline ?? `value ${fmt(c.reference)}`}</td>
    <td>${p.n.join("/")}</td><td class="num" data-estimate>${fmt(p.estimate)}</td>
    <td class="num" data-ci>${ci}</td><td>${verdictBadge(p.verdict)}</td></tr>`;
}

function claimHtml(c) {
  return html`<div class="claim" data-claim="${c.id}">
    <p><strong>${c.text}</strong> ${verdictBadge(c.verdict)}
      ${when(c.reason, () => html`<span class="muted">(${c.reason})</span>`)}</p>
    <p class="muted">Statistic <code>${c.statistic}</code>${when(c.metric, () => ` of ${c.metric}`)}.
      Rule: ${c.rule}.</p>
    <table class="table claim-pairs"><thead><tr><th>select</th><th>vs</th><th>seeds</th>
      <th>estimate</th><th>95% CI</th><th>verdict</th></tr></thead>
      <tbody>${c.pairs.map((p) => pairRow(c, p))}</tbody></table>
  </div>`;
}

export function renderClaims(el, claims) {
  setHtml(el, html`${claims.map(claimHtml)}`);
}
