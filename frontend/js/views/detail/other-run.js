// The second-run picker of the heatmap: other runs, same task first.
import { api } from "../../api.js";
import { html } from "../../html.js";

function optionHtml(r) {
  const c = r.config || {};
  const rate =
    c.dropout !== undefined && String(c.critic).includes("dropout") ? ` p=${c.dropout}` : "";
  return html`<option value="${r.id}">#${r.id} ${c.critic}${rate} · ${c.task} · seed ${c.seed}
    · ${r.status}</option>`;
}

export async function fillOtherPicker(sel, run) {
  const task = run.config?.task;
  try {
    const [same, all] = await Promise.all([
      api("/api/runs", { query: { task, limit: 200 } }),
      api("/api/runs", { query: { limit: 100 } }),
    ]);
    const seen = new Set([run.id]);
    const pick = (list) =>
      (list?.runs || [])
        .filter((r) => !seen.has(r.id))
        .map((r) => {
          seen.add(r.id);
          return optionHtml(r);
        });
    const a = pick(same);
    const b = pick(all);
    sel.innerHTML = html`<option value="">— another run —</option>
      ${a.length ? html`<optgroup label="Same task (${task})">${a}</optgroup>` : ""}
      ${b.length ? html`<optgroup label="Other tasks">${b}</optgroup>` : ""}`.text;
  } catch {
    // the picker stays empty
  }
}
