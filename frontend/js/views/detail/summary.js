// The stat cards under the header and the config table (non-defaults highlighted).
import { isObstacleTask } from "../../contract.js";
import { html, setHtml } from "../../html.js";
import { fmtNum, fmtPct, fmtSteps } from "../../util.js";

export function lastValue(arr, key) {
  for (let i = arr.length - 1; i >= 0; i--) {
    const v = arr[i][key];
    if (v !== null && v !== undefined && Number.isFinite(v)) return v;
  }
  return null;
}

export function renderStats(node, { run, episodes, evals }) {
  const eps = [...episodes.values()];
  const evs = [...evals.values()];
  const recent = eps.slice(-50);
  const share = (f) => (recent.length ? recent.filter(f).length / recent.length : null);
  const obstacle = isObstacleTask(run.config?.task);
  const items = [
    ["Env steps", fmtSteps(run.env_steps ?? 0)],
    ["Episodes", fmtNum(run.episodes ?? eps.length)],
    ["Test success", fmtPct(run.latest_test_success ?? lastValue(evs, "test_success"))],
    obstacle
      ? ["Safe success", fmtPct(lastValue(evs, "safe_success"))]
      : ["Train success (last 50)", fmtPct(share((r) => r.success))],
    ["Mean σ (last)", fmtNum(lastValue(eps, "sigma_mean"))],
    obstacle
      ? ["Collision episodes (last 50)", fmtPct(share((r) => (r.collisions || 0) > 0))]
      : ["Critic loss (last)", fmtNum(lastValue(eps, "critic_loss"))],
  ];
  setHtml(
    node,
    items.map(
      ([l, v]) =>
        html`<div class="card stat"><div class="label">${l}</div><div class="value">${v}</div></div>`,
    ),
  );
}

function shown(v) {
  if (Array.isArray(v)) return `(${v.join(", ")})`;
  if (v === null) return "auto";
  return typeof v === "number" ? fmtNum(v, 6) : String(v);
}

export function renderConfig(node, { run, defaults }) {
  const rows = Object.entries(run.config || {}).map(([k, v]) => {
    const d = defaults[k];
    const nondef = d !== undefined && JSON.stringify(d) !== JSON.stringify(v);
    const title = nondef ? `default ${JSON.stringify(d)}` : "default";
    return html`<div class="cfg-row${nondef ? " nondefault" : ""}" title="${title}">
      <span class="k">${k}</span><span class="v">${shown(v)}</span></div>`;
  });
  setHtml(node, rows);
}
