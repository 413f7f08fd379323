// New run / sweep (#/new): a form generated from TrainConfig's JSON schema.
// API validation errors (422) are shown next to the offending field.
// Components: fields.js (inputs), values.js (read/write), sweep-grid.js (grid + server
// preview), errors.js; the store holds the mode (single | sweep).
import { api, errorMessage, getSchema } from "../../api.js";
import { html, setHtml } from "../../html.js";
import { createStore } from "../../store.js";
import { errorBox, toast } from "../../util.js";
import { applyErrors, clearErrors, clearOnInput } from "./errors.js";
import { fmtDefault, groupsHtml, relevance, sameValue } from "./fields.js";
import { PRESETS } from "./presets.js";
import { clearGrid, fillGrid, gridHtml, mountPreview, readGrid } from "./sweep-grid.js";
import { getField, readConfig, readMeta, setField } from "./values.js";

export { PRESETS };

function presetsHtml() {
  return html`<div class="card card-pad presets-card"><div class="section-title"><h2>Presets</h2>
      <span class="muted small">fill the form; edit anything afterwards</span></div>
    <div class="presets">
      <button type="button" class="btn btn-sm" data-preset="defaults"
        title="Every field back to its default">Defaults</button>
      ${Object.entries(PRESETS).map(
        ([k, p]) =>
          html`<button type="button" class="btn btn-sm" data-preset="${k}" title="${p.title}">${p.label}</button>`,
      )}
    </div></div>`;
}

function sideHtml() {
  return html`<aside class="form-side">
    <div class="card card-pad">
      <div class="field"><label for="run-name">Name <span class="muted small">optional</span></label>
        <input id="run-name" name="__name" type="text" placeholder="auto: task/critic/p/seed"></div>
      <div class="field" style="margin-top:10px">
        <label for="run-tags">Tags <span class="muted small">comma separated</span></label>
        <input id="run-tags" name="__tags" type="text" placeholder="paper, fig4"></div>
    </div>
    <div class="card count-box sweep-only" hidden>
      <div class="muted small">This sweep will queue</div>
      <div class="big" id="sweep-count" aria-live="polite">1</div>
      <div class="muted small" id="sweep-count-label">run</div>
      <div class="server" id="sweep-server"></div>
    </div>
    <div class="card card-pad">
      <h3>Changed from defaults</h3>
      <ul class="summary-list" id="changed-list"></ul>
    </div>
    <div class="submit-row">
      <button type="submit" class="btn btn-primary" id="submit-btn">Launch run</button>
      <div class="error-box form-error" id="form-error" role="alert" hidden></div>
    </div>
  </aside>`;
}

function pageHtml(props, sections) {
  return html`<div class="page-head">
      <div><h1>New run / sweep</h1>
        <p class="muted">Every field of <code>TrainConfig</code>, with its default.
          Values are validated by the API.</p></div>
      <div class="page-actions">
        <div class="mode-switch" role="group" aria-label="Mode">
          <button type="button" data-mode="single" aria-pressed="true">Single run</button>
          <button type="button" data-mode="sweep" aria-pressed="false">Sweep</button>
        </div>
      </div>
    </div>
    <form id="run-form" class="form-layout" novalidate>
      <div class="form-main">
        ${presetsHtml()}
        <fieldset class="group sweep-only" id="sweep-panel" hidden>
          <legend>Sweep grid</legend>
          <p class="group-desc">Every combination of the values below is queued as one run; other fields come
            from the base config underneath.</p>
          <div class="sweep-grid">${gridHtml(props)}</div>
        </fieldset>
        ${groupsHtml(props, sections)}
      </div>
      ${sideHtml()}
    </form>`;
}

/** The schema's properties with the server's defaults filled in. */
function propsOf(schema) {
  const props = schema.properties || {};
  for (const [k, v] of Object.entries(schema.defaults || {})) {
    if (props[k] && props[k].default === undefined) props[k].default = v;
  }
  return props;
}

/** "changed" marks, the changed-from-defaults list, and why a field does not apply. */
function refreshFields(el, form, props) {
  const current = {};
  for (const name of Object.keys(props)) current[name] = getField(form, props, name);
  const items = [];
  for (const name of Object.keys(props)) {
    const box = form.querySelector(`.field[data-name="${name}"]`);
    if (!box) continue;
    const v = current[name];
    const changed =
      !sameValue(v, props[name].default) && !(v === "" && props[name].default === null);
    box.querySelector(".changed").hidden = !changed;
    if (changed) items.push(html`<li><span>${name}</span><span>${fmtDefault(v)}</span></li>`);
    const rel = relevance(props[name], current);
    box.classList.toggle("disabled", rel !== true);
    box.querySelector(".relevance").textContent = rel === true ? "" : `(${rel})`;
  }
  setHtml(
    el.querySelector("#changed-list"),
    items.length ? items : html`<li class="muted">nothing — paper defaults</li>`,
  );
}

export async function mount(el, ctx) {
  el.innerHTML = `<p class="loading">Loading the config schema…</p>`;
  let schema;
  try {
    schema = await getSchema();
  } catch (err) {
    const hint =
      "The form is built from <code>GET /api/schema</code>; check that the server is up, then reload.";
    el.innerHTML = errorBox(errorMessage(err), hint);
    return () => {};
  }
  const props = propsOf(schema);
  const known = new Set(Object.keys(props));
  el.innerHTML = pageHtml(props, schema["x-groups"]).text;
  const form = el.querySelector("#run-form");
  const submitBtn = el.querySelector("#submit-btn");
  const formError = el.querySelector("#form-error");
  const store = createStore({ mode: ctx.query.get("mode") === "sweep" ? "sweep" : "single" });
  const sweeping = () => store.get("mode") === "sweep";
  const body = () => ({
    base: readConfig(form, props).cfg,
    grid: readGrid(form, props),
    ...readMeta(form),
  });
  const preview = mountPreview(form, el, {
    read: body,
    knownFields: known,
    onCount: (n) => {
      submitBtn.textContent =
        n === null ? "Launch sweep" : `Launch sweep (${n} run${n === 1 ? "" : "s"})`;
    },
  });

  function refresh() {
    refreshFields(el, form, props);
    if (sweeping()) preview.refresh();
  }

  const renderMode = ({ mode }) => {
    for (const b of el.querySelectorAll("[data-mode]"))
      b.setAttribute("aria-pressed", String(b.dataset.mode === mode));
    for (const sec of el.querySelectorAll(".sweep-only")) sec.hidden = mode !== "sweep";
    submitBtn.textContent = mode === "sweep" ? "Launch sweep" : "Launch run";
    ctx.replaceQuery(new URLSearchParams(mode === "sweep" ? { mode: "sweep" } : {}));
    clearErrors(form, formError);
    refresh();
  };
  store.subscribe("mode", renderMode);
  for (const b of el.querySelectorAll("[data-mode]"))
    b.addEventListener("click", () => store.set({ mode: b.dataset.mode }));

  function applyPreset(key) {
    for (const name of Object.keys(props)) setField(form, props, name, props[name].default);
    const preset = PRESETS[key];
    if (key !== "defaults" && preset)
      for (const [k, v] of Object.entries(preset.values)) setField(form, props, k, v);
    clearGrid(form);
    if (preset?.grid) {
      fillGrid(form, preset.grid);
      if (!sweeping()) return store.set({ mode: "sweep" }); // sweep presets switch to sweep mode
    }
    clearErrors(form, formError);
    refresh();
  }
  for (const b of el.querySelectorAll("[data-preset]"))
    b.addEventListener("click", () => applyPreset(b.dataset.preset));

  form.addEventListener("input", (e) => {
    clearOnInput(e);
    refresh();
  });
  form.addEventListener("change", refresh);
  form.addEventListener("submit", (e) => {
    e.preventDefault();
    submit({ form, props, known, submitBtn, formError, sweeping: sweeping() });
  });

  await prefill(ctx.query, { form, props, applyPreset });
  renderMode(store.get()); // first render of the mode (and the URL)
  return preview.dispose;
}

/** #/new?from=<run id> clones a run's config; ?preset=tiny fills a preset. */
async function prefill(query, { form, props, applyPreset }) {
  const from = query.get("from");
  if (from) {
    try {
      const run = await api(`/api/runs/${encodeURIComponent(from)}`);
      for (const [k, v] of Object.entries(run.config || {})) setField(form, props, k, v);
      form.elements.__tags.value = (run.tags || []).join(", ");
      toast(`Form filled from run #${from}`, "info", 3000);
    } catch (err) {
      toast(`Could not load run #${from}: ${errorMessage(err)}`, "error");
    }
  } else if (query.get("preset") && PRESETS[query.get("preset")]) {
    applyPreset(query.get("preset"));
  }
}

function showSubmitError(form, formError, err, { sweeping, grid }) {
  const { first, shown } = applyErrors(form, err.fieldErrors || {}, { sweep: sweeping, grid });
  formError.hidden = false;
  const what = err.status === 422 ? "The API rejected" : "Error in";
  formError.textContent = shown.length
    ? `${what} ${shown.map((s) => `“${s}”`).join(", ")}:\n${errorMessage(err)}`
    : errorMessage(err);
  if (first) {
    first.scrollIntoView({ block: "center", behavior: "instant" });
    first.querySelector("input, select")?.focus({ preventScroll: true });
  }
}

async function submit({ form, props, known, submitBtn, formError, sweeping }) {
  clearErrors(form, formError);
  const { cfg, bad } = readConfig(form, props);
  if (Object.keys(bad).length) {
    const { first } = applyErrors(form, bad);
    formError.hidden = false;
    formError.textContent = "Fix the highlighted fields.";
    first?.querySelector("input, select")?.focus();
    return;
  }
  const meta = readMeta(form);
  const grid = sweeping ? readGrid(form, props) : null;
  submitBtn.disabled = true;
  const label = submitBtn.textContent;
  submitBtn.textContent = "Submitting…";
  try {
    if (!sweeping) {
      const body = { config: cfg, tags: meta.tags, name: meta.name };
      const res = await api("/api/runs", { method: "POST", body, knownFields: known });
      const run = res?.runs?.[0] || res?.run || res;
      toast(`Run #${run?.id ?? "?"} queued`, "ok");
      location.hash = run?.id !== undefined ? `#/runs/${run.id}` : "#/runs";
    } else {
      const body = { base: cfg, grid, name: meta.name, tags: meta.tags };
      const res = await api("/api/sweeps", { method: "POST", body, knownFields: known });
      const n = res?.runs?.length ?? 0;
      const sid = res?.sweep?.id;
      toast(
        `Sweep${sid !== undefined ? ` #${sid}` : ""} queued: ${n} run${n === 1 ? "" : "s"}`,
        "ok",
      );
      location.hash = sid !== undefined ? `#/runs?sweep=${sid}` : "#/runs";
    }
  } catch (err) {
    showSubmitError(form, formError, err, { sweeping, grid });
  } finally {
    submitBtn.disabled = false;
    submitBtn.textContent = label;
  }
}
