// Run header: title, meta line, progress bar, actions (cancel/retry/continue/clone/CSV/delete),
// error. Retry has two buttons: resume from the stored checkpoint, or start over from scratch.
// Continue asks for a larger budget and opens the new run, which trains on from this one's end.
import { api, errorMessage } from "../../api.js";
import { canCancel, canRetry } from "../../contract.js";
import { html, raw, setHtml, when } from "../../html.js";
import { openInRerun, records } from "../../rerun.js";
import {
  fmtDuration,
  fmtSteps,
  fmtTime,
  runElapsed,
  runProgress,
  statusBadge,
  toast,
} from "../../util.js";

/** Where a cluster ran the run (Ray executor): node IP and id, task id; full ids on hover. */
function placementHtml(r) {
  const task = r.task_id || "";
  return html`<span title="Ray node ${r.node_id}, task ${task}">
    node ${r.node_ip} ${r.node_id.slice(0, 8)} · task ${task.slice(0, 8)}</span>`;
}

function metaHtml(r) {
  const c = r.config || {};
  const items = [
    html`task <strong>${c.task}</strong>`,
    html`critic <strong>${c.critic}</strong>`,
    html`seed ${c.seed}`,
    r.sweep_id ? html`<a href="#/runs?sweep=${r.sweep_id}">sweep #${r.sweep_id}</a>` : null,
    html`created ${fmtTime(r.created_at)}`,
    r.started_at ? html`ran ${fmtDuration(runElapsed(r))}` : null,
    r.worker ? html`worker ${r.worker}` : null,
    r.node_id ? placementHtml(r) : null,
    r.attempts ? html`attempt ${r.attempts}` : null,
    r.code_version ? html`code ${String(r.code_version).slice(0, 10)}` : null,
    r.continued_from != null
      ? html`continues <a href="#/runs/${r.continued_from}">#${r.continued_from}</a>`
      : null,
    (r.tags || []).length ? r.tags.map((t) => html`<span class="tag">${t}</span>`) : null,
  ];
  return items.filter(Boolean).map((x) => html`<span>${x}</span>`);
}

function progressHtml(r) {
  const { frac, eta, done, total } = runProgress(r);
  let right = "";
  if (r.status === "running") right = eta !== null ? `ETA ${fmtDuration(eta)}` : "starting…";
  return html`<div class="progress" role="progressbar" aria-valuemin="0" aria-valuemax="100"
      aria-valuenow="${Math.round(frac * 100)}" aria-label="Progress">
      <div class="progress-bar status-${r.status}" style="width:${(frac * 100).toFixed(1)}%"></div></div>
    <div class="progress-text"><span>${fmtSteps(done)} / ${fmtSteps(total)} env steps
      · ${r.episodes ?? 0} episodes</span>
      <span>${right}</span></div>`;
}

function actionsHtml(r) {
  const cancelLabel = r.cancel_requested ? "Cancelling…" : "Cancel";
  const cancel = html`<button type="button" class="btn" data-act="cancel"${raw(r.cancel_requested ? " disabled" : "")}>
    ${cancelLabel}</button>`;
  return html`${when(canCancel(r.status), () => cancel)}
    ${when(canRetry(r.status), () => retryHtml(r))}
    ${when(r.can_continue, () => continueHtml())}
    <a class="btn" href="#/new?from=${r.id}">Clone…</a>
    <a class="btn" href="/api/runs/${r.id}/metrics.csv" download>CSV</a>
    ${when(records(r) && r.episodes > 0, () => rerunHtml(r))}
    ${when(
      r.status !== "running" || r.cancel_requested,
      () =>
        html`<button type="button" class="btn btn-danger-ghost" data-act="delete">Delete</button>`,
    )}`;
}

function retryHtml(r) {
  const at = r.checkpoint_episode;
  const label = at === null || at === undefined ? "Retry" : `Retry from episode ${at}`;
  return html`<button type="button" class="btn" data-act="retry"
      title="Keep the rows the stored checkpoint covers and resume from it">${label}</button>
    <button type="button" class="btn" data-act="retry-scratch"
      title="Delete this run's metrics and checkpoint, then train it again">Retry from scratch</button>`;
}

function continueHtml() {
  return html`<button type="button" class="btn" data-act="continue"
      title="A new run that trains on from this run's final checkpoint to a larger budget">Continue…</button>`;
}

/** Ask for the new budget; POST it and open the new run. */
async function continueRun(r) {
  const now = r.config?.steps ?? r.total_steps;
  const text = prompt(
    `Continue run #${r.id} to how many env steps (more than ${now})?`,
    String(now * 2),
  );
  if (text === null) return;
  const steps = Number(text.replaceAll(/[\s,_]/g, ""));
  const res = await api(`/api/runs/${r.id}/continue`, { method: "POST", body: { steps } });
  toast(`Run #${res.id} queued: continues #${r.id} to ${fmtSteps(steps)} env steps`, "ok");
  location.hash = `#/runs/${res.id}`;
}

/** POST body and success message of each action button. */
const ACTIONS = {
  cancel: { path: "cancel", body: undefined, done: "Cancel requested" },
  retry: {
    path: "retry",
    body: { from: "checkpoint" },
    done: "Queued again; resumes from the last checkpoint",
  },
  "retry-scratch": { path: "retry", body: { from: "scratch" }, done: "Queued again from scratch" },
};

function rerunHtml(r) {
  const hint = `Download, then: rerun run-${r.id}.rrd`;
  return html`<button type="button" class="btn" data-act="rerun"
      title="The run's recording in the Rerun viewer served from this machine">Open in Rerun</button>
    <a class="btn" href="/api/runs/${r.id}/recording.rrd" download="run-${r.id}.rrd" title="${hint}">Recording</a>`;
}

function errorHtml(r) {
  if (!r.error && !r.traceback) return "";
  const tb = html`<details><summary>Traceback</summary><pre class="error-pre">${r.traceback}</pre></details>`;
  return html`<div class="error-box" role="alert"><strong>Run failed:</strong> <span>${r.error || ""}</span>
    ${when(r.traceback, () => tb)}</div>`;
}

export function renderHeader($, r) {
  const c = r.config || {};
  const name = r.name || `${c.task}/${c.critic}`;
  setHtml(
    $("#d-title"),
    html`#${r.id} <span class="run-title-name">${name}</span> ${raw(statusBadge(r.status))}`,
  );
  setHtml($("#d-meta"), metaHtml(r));
  setHtml($("#d-progress"), progressHtml(r));
  setHtml($("#d-actions"), actionsHtml(r));
  setHtml($("#d-error"), errorHtml(r));
}

/** The run was deleted elsewhere: say so and leave only the way back. */
export function renderDeleted($) {
  setHtml(
    $("#d-error"),
    html`<div class="notice" role="status">This run was deleted (from another tab or by a sweep deletion).
      <a href="#/runs">Back to the runs</a>.</div>`,
  );
  setHtml($("#d-actions"), html`<a class="btn" href="#/runs">← Runs</a>`);
}

/** Button clicks in the header; `onRetried` clears what the retry rewrites. */
export function mountActions($, store, { onRetried }) {
  const runId = store.get("run").id;
  $("#d-actions").addEventListener("click", async (e) => {
    const b = e.target.closest("button[data-act]");
    if (!b) return;
    const act = b.dataset.act;
    if (act === "delete" && !confirm(`Delete run #${runId} and all its metrics?`)) return;
    const scratch = `Delete the metrics and checkpoint of run #${runId} and train it again?`;
    if (act === "retry-scratch" && !confirm(scratch)) return;
    if (act === "continue") {
      continueRun(store.get("run")).catch((err) =>
        toast(`continue: ${errorMessage(err)}`, "error", 8000),
      );
      return;
    }
    if (act === "rerun") {
      openInRerun(runId).catch((err) => toast(`Rerun: ${errorMessage(err)}`, "error", 8000));
      return;
    }
    b.disabled = true;
    try {
      if (act === "delete") {
        await api(`/api/runs/${runId}`, { method: "DELETE" });
        toast(`Run #${runId} deleted`, "ok");
        location.hash = "#/runs";
        return;
      }
      const { path, body, done } = ACTIONS[act];
      const res = await api(`/api/runs/${runId}/${path}`, { method: "POST", body });
      const upd = res && res.id !== undefined ? res : res?.run;
      if (path === "retry") onRetried();
      store.set({ run: upd ? { ...store.get("run"), ...upd } : { ...store.get("run") } });
      toast(done, "ok");
    } catch (err) {
      toast(`${act}: ${errorMessage(err)}`, "error", 8000);
      b.disabled = false;
    }
  });
}
