// Rerun side by side (#/rerun?runs=1,2): each run's recording in the viewer served
// from this machine, with the download and the command to open it locally.
import { errorMessage } from "../../api.js";
import { html, setHtml } from "../../html.js";
import { viewerFor } from "../../rerun.js";
import { errorBox } from "../../util.js";

function parseIds(text) {
  return (text || "")
    .split(",")
    .map((s) => Number(s))
    .filter((n) => Number.isInteger(n) && n > 0)
    .slice(0, 4);
}

function paneHtml(id, v) {
  const local = html`<a href="${v.download}" download>download</a>, then <code>${v.command}</code>`;
  return html`<section class="card rerun-pane" data-run="${id}">
    <div class="section-title"><h2><a href="#/runs/${id}">Run #${id}</a></h2>
      <span class="muted small">episodes &lt; ${v.episode} · ${local}</span></div>
    <iframe class="rerun-frame" src="${v.url}" title="Rerun viewer, run ${id}"></iframe></section>`;
}

export async function mount(el, ctx) {
  const ids = parseIds(ctx.query.get("runs"));
  setHtml(
    el,
    html`<div class="page-head"><div><h1>Rerun: ${ids.map((i) => `#${i}`).join(" · ")}</h1>
      <p class="muted">Each recording in the Rerun viewer served from this machine.</p></div>
      <div class="page-actions"><a class="btn" href="#/compare?runs=${ids.join(",")}">← Compare</a></div>
    </div><div id="rr-panes" class="rerun-panes">Loading…</div>`,
  );
  const panes = el.querySelector("#rr-panes");
  const results = await Promise.allSettled(ids.map((id) => viewerFor(id)));
  if (!ctx.isCurrent()) return () => {};
  setHtml(
    panes,
    results.map((r, i) =>
      r.status === "fulfilled"
        ? paneHtml(ids[i], r.value)
        : html`<section class="card rerun-pane">${errorBox(`Run #${ids[i]}: ${errorMessage(r.reason)}`)}</section>`,
    ),
  );
  return () => {};
}
