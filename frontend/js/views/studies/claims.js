// A figure's claims: the sentence, the rule fixed before the runs, per pair the estimate with
// its 95% CI over seeds, and the verdict (never "holds" on an interval touching the reference).
import { esc } from "../../util.js";

const fmt = (v) => (v === null || v === undefined ? "–" : Number(v).toPrecision(3));

export function verdictBadge(v) {
  return `<span class="verdict verdict-${esc(v)}" data-verdict="${esc(v)}">${esc(v)}</span>`;
}

export function renderClaims(el, claims) {
  el.innerHTML = claims.map((c) => `<div class="claim" data-claim="${esc(c.id)}">
      <p><strong>${esc(c.text)}</strong> ${verdictBadge(c.verdict)}${c.reason ? ` <span class="muted">(${esc(c.reason)})</span>` : ""}</p>
      <p class="muted">Statistic <code>${esc(c.statistic)}</code>${c.metric ? ` of ${esc(c.metric)}` : ""}. Rule: ${esc(c.rule)}.</p>
      <table class="table claim-pairs"><thead><tr><th>select</th><th>vs</th><th>seeds</th><th>estimate</th><th>95% CI</th><th>verdict</th></tr></thead><tbody>
      ${c.pairs.map((p) => `<tr><td>${esc(p.select)}</td><td>${esc(p.baseline ?? `value ${fmt(c.reference)}`)}</td><td>${p.n.join("/")}</td><td class="num" data-estimate>${fmt(p.estimate)}</td><td class="num" data-ci>${p.low === null ? "–" : `[${fmt(p.low)}, ${fmt(p.high)}]`}</td><td>${verdictBadge(p.verdict)}</td></tr>`).join("")}
      </tbody></table></div>`).join("");
}
