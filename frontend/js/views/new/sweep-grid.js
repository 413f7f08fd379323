// The sweep grid: text inputs are sent to the server as typed (it parses ranges:
// "0:3" is 0, 1, 2, stop excluded); the run count and any syntax error come from
// POST /api/sweeps/preview.
import { api, errorMessage } from "../../api.js";
import { html } from "../../html.js";
import { debounce } from "../../util.js";

// sweep dimensions: which config field each grid input sets
const GRID_DIMS = [
  {
    key: "seed",
    label: "Seeds",
    kind: "text",
    placeholder: "0:5 or 0,1,2",
    help: "start:stop (stop excluded) or a comma list.",
  },
  { key: "critic", label: "Critics", kind: "checks" },
  { key: "task", label: "Tasks", kind: "checks" },
  { key: "goal_selection", label: "Goal selection", kind: "checks" },
  {
    key: "dropout",
    label: "Dropout rates",
    kind: "text",
    placeholder: "0.05, 0.1, 0.2, 0.5",
    help: "Comma list (paper Fig. 4: 0.05–0.5).",
  },
  {
    key: "ucb_rho",
    label: "UCB ρ",
    kind: "text",
    placeholder: "0, 0.5, 1",
    help: "Comma list; >0 only with dropout critics.",
  },
];

function dimHtml(d, values) {
  const input =
    d.kind === "checks"
      ? html`<div class="checks" role="group" aria-label="${d.label}">${values.map(
          (v) =>
            html`<label><input type="checkbox" name="grid-${d.key}" value="${v}"> ${v}</label>`,
        )}</div>`
      : html`<input id="g-${d.key}" type="text" name="grid-${d.key}" placeholder="${d.placeholder || ""}"
          autocomplete="off">`;
  return html`<div class="field" data-grid="${d.key}">
    <label for="g-${d.key}"><span>${d.label} <span class="fname muted">${d.key}</span></span></label>${input}
    <div class="hint">${d.help || "Tick none to keep the base value."}</div>
    <div class="field-error" id="ge-${d.key}" role="alert"></div></div>`;
}

/** The grid inputs for the dimensions the schema has. */
export function gridHtml(props) {
  return GRID_DIMS.filter((d) => props[d.key]).map((d) => dimHtml(d, props[d.key]?.enum || []));
}

/** Grid as the server takes it: ticked values as lists, text exactly as typed. */
export function readGrid(form, props) {
  const grid = {};
  for (const d of GRID_DIMS) {
    if (!props[d.key]) continue;
    if (d.kind === "checks") {
      const vals = [...form.querySelectorAll(`input[name="grid-${d.key}"]:checked`)].map(
        (i) => i.value,
      );
      if (vals.length) grid[d.key] = vals;
    } else {
      const text = form.elements[`grid-${d.key}`].value.trim();
      if (text) grid[d.key] = text;
    }
  }
  return grid;
}

export function clearGrid(form) {
  for (const i of form.querySelectorAll("[name^='grid-']")) {
    if (i.type === "checkbox") i.checked = false;
    else i.value = "";
  }
}

export function fillGrid(form, grid) {
  for (const [k, v] of Object.entries(grid)) {
    if (Array.isArray(v)) {
      for (const val of v) {
        const cb = [...form.querySelectorAll(`input[name="grid-${k}"]`)].find(
          (i) => i.value === val,
        );
        if (cb) cb.checked = true;
      }
    } else if (form.elements[`grid-${k}`]) form.elements[`grid-${k}`].value = v;
  }
}

function setGridError(form, key, msg) {
  const box = form.querySelector(`[data-grid="${key}"]`);
  if (!box) return;
  box.classList.toggle("has-error", !!msg);
  box.querySelector(".field-error").textContent = msg || "";
  box.dataset.serverError = msg ? "1" : "";
}

/**
 * The count box: asks the server how many runs the grid gives (debounced) and shows
 * its answer, or its 422 message next to the grid input it names.
 * `read()` returns {base, grid, name, tags}; `onCount(n)` labels the submit button.
 */
export function mountPreview(form, el, { read, onCount, knownFields }) {
  const countEl = el.querySelector("#sweep-count");
  const countLabel = el.querySelector("#sweep-count-label");
  const serverEl = el.querySelector("#sweep-server");
  let abort = null;
  const show = (n) => {
    countEl.textContent = n === null ? "–" : String(n);
    countLabel.textContent = n === 1 ? "run" : "runs";
    onCount(n);
  };
  const ask = debounce(async () => {
    const body = read();
    if (abort) abort.abort();
    abort = new AbortController();
    serverEl.textContent = "checking with the server…";
    serverEl.className = "server";
    try {
      const res = await api("/api/sweeps/preview", {
        method: "POST",
        body,
        signal: abort.signal,
        knownFields,
      });
      for (const key of Object.keys(body.grid)) setGridError(form, key, "");
      const count = res?.count;
      serverEl.textContent = Number.isFinite(count)
        ? `server: ${count} valid combination${count === 1 ? "" : "s"}`
        : "";
      show(Number.isFinite(count) ? count : null);
    } catch (err) {
      if (err.name === "AbortError") return;
      const fe = err.fieldErrors || {};
      for (const key of Object.keys(body.grid)) setGridError(form, key, fe[`grid.${key}`] || "");
      serverEl.className = "server field-error";
      serverEl.textContent = errorMessage(err);
      show(null);
    }
  }, 350);
  /** Mark base fields a grid dimension overrides; then ask the server. */
  function refresh() {
    const grid = read().grid;
    for (const d of GRID_DIMS) {
      const box = form.querySelector(`.field[data-name="${d.key}"]`);
      if (!box) continue;
      box.classList.toggle("overridden", grid[d.key] !== undefined);
      if (grid[d.key] !== undefined)
        box.querySelector(".relevance").textContent = "(set by the sweep grid)";
    }
    countEl.textContent = "…";
    ask();
  }
  const dispose = () => {
    ask.cancel();
    if (abort) abort.abort();
  };
  return { refresh, dispose };
}
