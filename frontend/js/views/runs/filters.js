// The filter bar of the runs view; filter values live in the store (`filters`, `limit`).
import { api, getSchema } from "../../api.js";
import { allStatuses } from "../../contract.js";
import { attr, html, setHtml } from "../../html.js";
import { debounce } from "../../util.js";

export const FILTER_KEYS = ["status", "task", "critic", "tag", "sweep"];
export const PAGE_SIZES = [50, 100, 200, 500];

function options(values, selected, allLabel) {
  return html`<option value="">${allLabel}</option>${values.map((v) => {
    const value = v.value ?? v;
    const on = String(value) === String(selected ?? "");
    return html`<option value="${value}"${attr("selected", on)}>${v.label ?? v}</option>`;
  })}`;
}

/** The filter form, filled from the store. */
export function filtersHtml({ filters, limit }) {
  const sweep = filters.sweep ? [{ value: filters.sweep, label: `#${filters.sweep}` }] : [];
  const sizes = PAGE_SIZES.map((n) => html`<option${attr("selected", n === limit)}>${n}</option>`);
  return html`<form class="filters card" id="filters" role="search" aria-label="Filter runs">
    <label>Status<select name="status">${options(allStatuses(), filters.status, "any")}</select></label>
    <label>Task<select name="task">${options([], filters.task, "any")}</select></label>
    <label>Critic<select name="critic">${options([], filters.critic, "any")}</select></label>
    <label>Tag<input name="tag" type="search" value="${filters.tag}" placeholder="tag" size="10"></label>
    <label>Sweep<select name="sweep">${options(sweep, filters.sweep, "any")}</select></label>
    <label>Per page<select name="limit">${sizes}</select></label>
    <button type="button" class="btn btn-ghost" id="clear-filters">Clear filters</button>
  </form>`;
}

/** Wire the form to the store; task/critic lists come from the config schema, sweeps from the API. */
export function mountFilters(form, store) {
  const fill = (name, vals) => {
    const sel = form.elements[name];
    if (sel && Array.isArray(vals)) setHtml(sel, options(vals, store.get("filters")[name], "any"));
  };
  getSchema()
    .then((schema) => {
      const props = schema?.properties || {};
      fill("task", props.task?.enum);
      fill("critic", props.critic?.enum);
    })
    .catch(() => {}); // the view shows the server error itself
  api("/api/sweeps")
    .then((data) => {
      const list = Array.isArray(data) ? data : data?.sweeps || [];
      fill(
        "sweep",
        list.map((s) => ({ value: s.id, label: `#${s.id}${s.name ? ` ${s.name}` : ""}` })),
      );
    })
    .catch(() => {}); // the sweep filter keeps its current value

  const read = () => {
    const filters = {};
    for (const k of FILTER_KEYS) filters[k] = (form.elements[k].value || "").trim();
    store.set({ filters, limit: Number(form.elements.limit.value) || 100, offset: 0 });
  };
  form.addEventListener("change", (e) => {
    if (e.target.name !== "tag") read();
  });
  form.elements.tag.addEventListener("input", debounce(read, 350));
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    read();
  });
  form.querySelector("#clear-filters").addEventListener("click", () => clearFilters(form, store));
  // a filter set elsewhere (a deleted sweep) shows in the form
  store.subscribe("filters", ({ filters }) => {
    for (const k of FILTER_KEYS)
      if (form.elements[k].value !== filters[k]) form.elements[k].value = filters[k];
  });
}

export function clearFilters(form, store) {
  const filters = Object.fromEntries(FILTER_KEYS.map((k) => [k, ""]));
  for (const k of FILTER_KEYS) form.elements[k].value = "";
  store.set({ filters, offset: 0 });
}
