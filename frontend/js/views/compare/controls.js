// Compare controls: metric, band, smoothing, seeds on/off, group-by chips.
import { attr, html } from "../../html.js";
import { CONFIG_GROUP_FIELDS } from "../../util.js";
import { METRICS } from "./plot.js";

function seg(name, items, value) {
  const buttons = items.map(
    ([v, l]) =>
      html`<button type="button" data-value="${v}" aria-pressed="${String(v) === String(value)}">${l}</button>`,
  );
  return html`<div class="seg" role="group" aria-label="${name}" data-seg="${name}">${buttons}</div>`;
}

export function controlsHtml({ metric, band, smooth, seeds }) {
  const metricOptions = METRICS.map(
    (m) =>
      html`<option value="${m.value}"${attr("selected", m.value === metric)}>${m.label}</option>`,
  );
  return html`<div class="card controls" id="cmp-controls">
    <label class="ctl"><span>Metric</span><select id="metric">${metricOptions}</select></label>
    <div class="ctl"><span>Band</span>${seg(
      "band",
      [
        ["ci", "95% CI"],
        ["std", "± std"],
        ["none", "none"],
      ],
      band,
    )}</div>
    <div class="ctl"><span>Smoothing</span>${seg(
      "smooth",
      [
        [0, "raw"],
        [50, "MA 50"],
      ],
      smooth,
    )}</div>
    <label class="ctl"><input type="checkbox" id="seeds-toggle"${attr("checked", seeds)}> individual seeds</label>
    <div class="ctl" style="flex-basis:100%"><span>Group by</span><div class="groupby" id="groupby"></div></div>
  </div>`;
}

/** Config fields whose values differ between the runs (in CONFIG_GROUP_FIELDS order). */
export function varyingFields(runs) {
  const cfgs = [...runs.values()].map((r) => r.config || {});
  if (cfgs.length < 2) return [];
  return CONFIG_GROUP_FIELDS.filter((f) => new Set(cfgs.map((c) => JSON.stringify(c[f]))).size > 1);
}

/**
 * Default grouping: fields that vary, minus those that only restate an earlier one
 * (goal_selection follows critic for nn).
 */
export function defaultGroupBy(runs) {
  const cfgs = [...runs.values()].map((r) => r.config || {});
  const distinct = (fs) =>
    new Set(cfgs.map((c) => fs.map((f) => JSON.stringify(c[f])).join("|"))).size;
  const chosen = [];
  for (const f of varyingFields(runs).filter((x) => x !== "seed" && x !== "task")) {
    if (distinct([...chosen, f]) > distinct(chosen)) chosen.push(f);
  }
  return chosen.length ? chosen : ["critic"];
}

export function groupByHtml(runs, groupBy) {
  const vary = varyingFields(runs);
  const fields = [...new Set([...CONFIG_GROUP_FIELDS.slice(0, 5), ...vary, ...groupBy])];
  const others = [...new Set([...runs.values()].flatMap((r) => Object.keys(r.config || {})))]
    .filter((f) => !fields.includes(f))
    .sort();
  const chip = (f) => {
    const on = groupBy.includes(f);
    const title = vary.includes(f)
      ? "differs between the selected runs"
      : "same for every selected run";
    return html`<label class="chip${vary.includes(f) ? " varies" : ""}${on ? " on" : ""}" title="${title}">
      <input type="checkbox" value="${f}"${attr("checked", on)}>${f}</label>`;
  };
  const more = html`<select class="chip-more" aria-label="Group by another config field">
    <option value="">+ field…</option>
    ${others.map((f) => html`<option>${f}</option>`)}</select>`;
  return html`${fields.map(chip)}${others.length ? more : ""}
    <span class="muted small" style="align-self:center;margin-left:6px">• differs between runs</span>`;
}

/** Wire the controls to the store; `reload` refetches from the API, `redraw` only redraws. */
export function mountControls(el, store, { reload, redraw }) {
  const groupEl = el.querySelector("#groupby");
  el.querySelector("#metric").addEventListener("change", (e) => {
    store.set({ metric: e.target.value });
    reload();
  });
  el.querySelector("#cmp-controls").addEventListener("click", (e) => {
    const b = e.target.closest(".seg button");
    if (!b) return;
    const which = b.parentElement.dataset.seg;
    for (const x of b.parentElement.querySelectorAll("button"))
      x.setAttribute("aria-pressed", String(x === b));
    if (which === "band") {
      const prev = store.get("band");
      const band = b.dataset.value;
      store.set({ band });
      // CI and std come from different requests; "none" only hides the band
      if (prev !== "none" && band !== "none" && band !== prev) reload();
      else redraw();
    }
    if (which === "smooth") {
      store.set({ smooth: Number(b.dataset.value) });
      reload();
    }
  });
  el.querySelector("#seeds-toggle").addEventListener("change", (e) => {
    store.set({ seeds: e.target.checked });
    redraw();
  });
  groupEl.addEventListener("change", (e) => {
    if (e.target.classList.contains("chip-more")) {
      if (!e.target.value) return;
      store.set({ groupBy: [...store.get("groupBy"), e.target.value] });
      renderGroupBy(groupEl, store);
      reload();
      return;
    }
    store.set({ groupBy: [...groupEl.querySelectorAll("input:checked")].map((i) => i.value) });
    for (const c of groupEl.querySelectorAll(".chip"))
      c.classList.toggle("on", c.querySelector("input").checked);
    reload();
  });
}

export function renderGroupBy(groupEl, store) {
  groupEl.innerHTML = groupByHtml(store.get("runs"), store.get("groupBy") || []).text;
}
