// Compare without runs: type ids, or pick a recent sweep.
import { api } from "../../api.js";
import { html, raw } from "../../html.js";
import { emptyState } from "../../util.js";

/** "1-4, 9" -> [1, 2, 3, 4, 9] (run ids, at most 500). */
export function parseIdList(text) {
  const list = [];
  for (const part of text.split(/[,\s]+/).filter(Boolean)) {
    const m = /^(\d+)-(\d+)$/.exec(part);
    if (m) for (let i = +m[1]; i <= +m[2] && list.length < 500; i++) list.push(i);
    else if (/^\d+$/.test(part)) list.push(+part);
  }
  return list;
}

export function mountPicker(el) {
  const body = html`<p>Tick runs on the <a href="#/runs">Runs</a> page and press <strong>Compare</strong>,
      or type run ids here:</p>
    <form id="ids-form" class="inline-form"><label class="sr-only" for="ids-input">Run ids</label>
      <input id="ids-input" placeholder="e.g. 1-4, 9" size="18">${" "}<button class="btn btn-primary"
        type="submit">Compare</button></form>
    <div id="recent-sweeps"></div>
    <p class="muted small">Tip: filter the Runs page by a sweep and press <em>Compare all</em> in its banner
      (paper Fig. 4 for a dropout sweep).</p>`;
  el.innerHTML = html`<div class="page-head"><div><h1>Compare</h1>
    <p class="muted">Learning curves of several runs, grouped by any config field.</p></div></div>
    ${raw(emptyState("No runs selected", body.text))}`.text;
  api("/api/sweeps")
    .then((data) => {
      const list = (data?.sweeps || []).slice(0, 6);
      if (!list.length) return;
      const links = list.map(
        (sw, i) => html`${i ? " " : ""}<a class="btn btn-sm"
          href="#/compare?sweep=${sw.id}">#${sw.id}${sw.name ? ` ${sw.name}` : ""}
          ${" "}<span class="muted">(${sw.total ?? "?"} runs)</span></a>`,
      );
      el.querySelector("#recent-sweeps").innerHTML =
        html`<p>Or compare a recent sweep: ${links}</p>`.text;
    })
    .catch(() => {}); // the id box still works
  el.querySelector("#ids-form").addEventListener("submit", (e) => {
    e.preventDefault();
    const list = parseIdList(el.querySelector("#ids-input").value);
    if (list.length) location.hash = `#/compare?runs=${list.join(",")}`;
  });
}
