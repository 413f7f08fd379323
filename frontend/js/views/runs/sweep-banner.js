// A sweep filter shows the sweep: its grid, status counts and sweep-wide actions.
import { api, errorMessage } from "../../api.js";
import { allStatuses, isActive } from "../../contract.js";
import { html, setHtml, when } from "../../html.js";
import { throttle, toast } from "../../util.js";

const CANCEL = html`<button type="button" class="btn btn-sm" data-sweep-act="cancel">Cancel sweep</button>`;
const DELETE = html`<button type="button" class="btn btn-sm btn-danger-ghost"
  data-sweep-act="delete">Delete sweep</button>`;

function bannerHtml(sw) {
  const counts = sw.counts || {};
  const grid = Object.entries(sw.grid || {}).map(
    ([k, v], i) => html`${when(i, () => " · ")}<code>${k}</code> ${(v || []).join(", ")}`,
  );
  const active = allStatuses().some((st) => isActive(st) && counts[st]);
  const countsHtml = allStatuses()
    .filter((x) => counts[x])
    .map((x) => html` · <span class="count count-${x}">${counts[x]} ${x}</span>`);
  return html`<div class="card card-pad sweep-banner">
    <div><h2>Sweep #${sw.id}${when(sw.name, () => html` · ${sw.name}`)}</h2>
      <div class="muted small">${grid.length ? grid : "no grid"} · ${sw.total ?? (sw.runs || []).length}
        runs${countsHtml}</div></div>
    <div class="page-actions">
      <a class="btn btn-sm" href="#/compare?sweep=${sw.id}">Compare all</a>
      <a class="btn btn-sm" href="/api/sweeps/${sw.id}/metrics.csv" download>CSV</a>
      ${active ? CANCEL : DELETE}
    </div></div>`;
}

/** Keeps `banner` in step with the store's sweep filter; returns {refresh, dispose}. */
export function mountSweepBanner(banner, store, { reload }) {
  async function load() {
    const sid = store.get("filters").sweep;
    if (!sid) return setHtml(banner, "");
    try {
      const sw = await api(`/api/sweeps/${encodeURIComponent(sid)}`);
      if (store.get("filters").sweep === sid) setHtml(banner, bannerHtml(sw));
    } catch (err) {
      const gone = html`<div class="notice">Sweep #${sid} does not exist (any more).</div>`;
      setHtml(banner, err.status === 404 ? gone : "");
    }
  }
  banner.addEventListener("click", async (e) => {
    const b = e.target.closest("button[data-sweep-act]");
    if (!b) return;
    const sid = store.get("filters").sweep;
    const act = b.dataset.sweepAct;
    if (act === "delete" && !confirm(`Delete sweep #${sid} and all its runs?`)) return;
    b.disabled = true;
    try {
      if (act === "cancel") {
        await api(`/api/sweeps/${sid}/cancel`, { method: "POST" });
        toast(`Cancel requested for sweep #${sid}`, "ok");
        reload();
      } else {
        await api(`/api/sweeps/${sid}`, { method: "DELETE" });
        toast(`Sweep #${sid} deleted`, "ok");
        store.set({ filters: { ...store.get("filters"), sweep: "" } });
      }
    } catch (err) {
      toast(`${act} sweep #${sid}: ${errorMessage(err)}`, "error", 8000);
      b.disabled = false;
    }
  });
  const refresh = throttle(load, 2000);
  return { load, refresh, dispose: refresh.cancel };
}
