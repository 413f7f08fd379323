// New run / sweep (#/new): a form generated from TrainConfig's JSON schema.
// API validation errors (422) are shown next to the offending field.
import { api, errorMessage, getSchema } from "../api.js";
import { esc, fmtNum, parseIntList, parseFloatList, debounce, toast, errorBox } from "../util.js";

// Presentation only: which section a field sits in. Unknown fields land in "Other",
// so the form still shows every property of the schema.
const GROUPS = [
  { title: "What to train", open: true, fields: ["task", "critic", "seed", "steps"] },
  { title: "Bayesian critics", open: true, desc: "MC Dropout (eqs. 5–7), Deep Ensemble (eqs. 8–9), Concrete Dropout, UCB term (eq. 11).", fields: ["dropout", "mc_samples", "target_samples", "ensemble_size", "concrete_weight_reg", "concrete_dropout_reg", "ucb_rho"] },
  { title: "Uncertainty-based sampling", open: true, desc: "Paper IV-A: candidate goals scored by the critic's predictive σ.", fields: ["goal_selection", "n_candidates"] },
  { title: "Evaluation, grids, checkpoints", open: true, fields: ["eval_every", "eval_episodes", "grid_size", "grid_every", "checkpoint_every"] },
  { title: "Networks", open: false, fields: ["hidden", "layers", "lr_actor", "lr_critic"] },
  { title: "DDPG + HER", open: false, fields: ["batch_size", "buffer_size", "gamma", "tau", "action_l2", "noise_eps", "random_eps", "her_k", "clip_obs", "episodes_per_cycle", "updates_per_cycle", "norm_clip"] },
  { title: "Safety (obstacle tasks)", open: false, desc: "Paper IV-B, reward of eq. 10.", fields: ["alpha1", "alpha2", "delta", "obstacle_pos", "obstacle_size", "planar_height"] },
  { title: "System", open: false, fields: ["torch_threads", "pipeline"] },
];

const UNCERTAIN = new Set(["mc_dropout", "ensemble", "concrete_dropout"]);
const DROPOUT = new Set(["mc_dropout", "concrete_dropout"]);
const RELEVANCE = {
  dropout: (c) => DROPOUT.has(c.critic) || `used by mc_dropout / concrete_dropout`,
  mc_samples: (c) => UNCERTAIN.has(c.critic) && c.critic !== "ensemble" || `used by dropout critics`,
  target_samples: (c) => DROPOUT.has(c.critic) || `used by dropout critics`,
  ensemble_size: (c) => c.critic === "ensemble" || `used by the ensemble critic`,
  concrete_weight_reg: (c) => c.critic === "concrete_dropout" || `used by concrete_dropout`,
  concrete_dropout_reg: (c) => c.critic === "concrete_dropout" || `used by concrete_dropout`,
  ucb_rho: (c) => DROPOUT.has(c.critic) || `eq. 11: dropout critics only`,
  goal_selection: (c) => UNCERTAIN.has(c.critic) || `critic nn has no σ: goals are uniform`,
  alpha1: (c) => String(c.task).startsWith("reach_obstacle") || `obstacle tasks only`,
  alpha2: (c) => String(c.task).startsWith("reach_obstacle") || `obstacle tasks only`,
  obstacle_pos: (c) => String(c.task).startsWith("reach_obstacle") || `obstacle tasks only`,
  obstacle_size: (c) => String(c.task).startsWith("reach_obstacle") || `obstacle tasks only`,
  planar_height: (c) => String(c.task).endsWith("_2d") || `2-D tasks only`,
};

export const PRESETS = {
  tiny: { label: "Tiny smoke test", title: "reach_2d, 300 steps: finishes in well under a minute", values: { task: "reach_2d", critic: "mc_dropout", steps: 300, eval_every: 2, eval_episodes: 2, n_candidates: 64, grid_size: 16, batch_size: 64, hidden: 64 } },
  fig3: { label: "Fig. 3 (2-D reach)", title: "reach_2d with MC Dropout, 10k steps, argmax goals", values: { task: "reach_2d", critic: "mc_dropout", steps: 10000, goal_selection: "argmax" } },
  fig5: { label: "Fig. 5 (2-D obstacle)", title: "reach_obstacle_2d with MC Dropout, 10k steps", values: { task: "reach_obstacle_2d", critic: "mc_dropout", steps: 10000 } },
  fig4: { label: "Fig. 4 sweep (dropout rates)", title: "Sweep: MC Dropout p in 0.05-0.5 on push, 5 seeds", values: { task: "push", critic: "mc_dropout" }, grid: { seed: "0-4", dropout: "0.05, 0.1, 0.2, 0.5" } },
  critics: { label: "Critics sweep", title: "Sweep: nn vs MC Dropout vs Deep Ensemble on reach_2d, 3 seeds", values: { task: "reach_2d", steps: 10000 }, grid: { seed: "0-2", critic: ["nn", "mc_dropout", "ensemble"], goal_selection: [] } },
};

// sweep dimensions: which config field each grid input sets
const GRID_DIMS = [
  { key: "seed", label: "Seeds", kind: "intlist", placeholder: "0-4 or 0,1,2", help: "A range like 0-4 or a comma list." },
  { key: "critic", label: "Critics", kind: "checks" },
  { key: "task", label: "Tasks", kind: "checks" },
  { key: "goal_selection", label: "Goal selection", kind: "checks" },
  { key: "dropout", label: "Dropout rates", kind: "floatlist", placeholder: "0.05, 0.1, 0.2, 0.5", help: "Comma list (paper Fig. 4: 0.05–0.5)." },
  { key: "ucb_rho", label: "UCB ρ", kind: "floatlist", placeholder: "0, 0.5, 1", help: "Comma list; >0 only with dropout critics." },
];

function fieldType(prop) {
  if (prop.enum) return "enum";
  if (prop.anyOf) {
    const nonNull = prop.anyOf.filter((p) => p.type !== "null");
    if (nonNull.length === 1) return { nullable: true, ...fieldTypeObj(nonNull[0]) };
  }
  return fieldTypeObj(prop).kind;
}
function fieldTypeObj(p) {
  if (p.enum) return { kind: "enum", sub: p };
  if (p.type === "array") return { kind: "tuple", sub: p };
  if (p.type === "integer") return { kind: "integer", sub: p };
  if (p.type === "number") return { kind: "number", sub: p };
  if (p.type === "boolean") return { kind: "boolean", sub: p };
  return { kind: "string", sub: p };
}
function describeType(prop) {
  const t = fieldType(prop);
  if (typeof t === "object") return { kind: t.kind, nullable: true, sub: t.sub };
  // a null default means "let the model decide" (e.g. goal_selection: argmax, uniform for nn)
  return { kind: t, nullable: prop.default === null, sub: prop };
}

function rangeText(sub, kind) {
  const lo = sub.minimum !== undefined ? `${fmtNum(sub.minimum)} ≤ ` : sub.exclusiveMinimum !== undefined ? `${fmtNum(sub.exclusiveMinimum)} < ` : "";
  const hi = sub.maximum !== undefined ? ` ≤ ${fmtNum(sub.maximum)}` : sub.exclusiveMaximum !== undefined ? ` < ${fmtNum(sub.exclusiveMaximum)}` : "";
  if (!lo && !hi) return "";
  return `${lo}${kind === "integer" ? "n" : "x"}${hi}`;
}

function fmtDefault(v) {
  if (v === null || v === undefined) return "auto";
  if (Array.isArray(v)) return `(${v.join(", ")})`;
  return typeof v === "number" ? fmtNum(v, 6) : String(v);
}

function inputHtml(name, prop, t) {
  const id = `f-${name}`;
  const sub = t.sub;
  const def = prop.default;
  if (t.kind === "enum") {
    return `<select id="${id}" name="${name}" data-field="${name}">${t.nullable ? `<option value=""${def === null || def === undefined ? " selected" : ""}>auto (default)</option>` : ""}${sub.enum.map((v) => `<option value="${esc(v)}"${v === def ? " selected" : ""}>${esc(v)}</option>`).join("")}</select>`;
  }
  if (t.kind === "boolean") return `<input id="${id}" type="checkbox" name="${name}" data-field="${name}"${def ? " checked" : ""}>`;
  if (t.kind === "tuple") {
    const n = (sub.prefixItems || []).length || sub.minItems || (Array.isArray(def) ? def.length : 3);
    const labels = n === 3 ? ["x", "y", "z"] : [];
    let h = `<div class="tuple" role="group" aria-labelledby="l-${name}">`;
    for (let i = 0; i < n; i++) h += `<input id="${i === 0 ? id : `${id}-${i}`}" type="number" step="any" name="${name}.${i}" data-field="${name}" data-index="${i}" value="${esc(Array.isArray(def) ? def[i] : "")}" aria-label="${name} ${labels[i] || i}" placeholder="${labels[i] || ""}">`;
    return `${h}</div>`;
  }
  if (t.kind === "integer" || t.kind === "number") {
    const attrs = [];
    const min = sub.minimum ?? sub.exclusiveMinimum;
    const max = sub.maximum ?? sub.exclusiveMaximum;
    if (min !== undefined) attrs.push(`min="${t.kind === "integer" && sub.minimum === undefined ? min + 1 : min}"`);
    if (max !== undefined) attrs.push(`max="${t.kind === "integer" && sub.maximum === undefined ? max - 1 : max}"`);
    attrs.push(`step="${t.kind === "integer" ? 1 : "any"}"`);
    return `<input id="${id}" type="number" inputmode="${t.kind === "integer" ? "numeric" : "decimal"}" name="${name}" data-field="${name}" ${attrs.join(" ")} value="${def === null || def === undefined ? "" : esc(def)}"${t.nullable ? ' placeholder="auto"' : ""}>`;
  }
  return `<input id="${id}" type="text" name="${name}" data-field="${name}" value="${esc(def ?? "")}">`;
}

function fieldHtml(name, prop) {
  const t = describeType(prop);
  const range = t.kind === "integer" || t.kind === "number" ? rangeText(t.sub, t.kind) : "";
  return `<div class="field" data-name="${name}">
    <label id="l-${name}" for="f-${name}"><span class="fname">${esc(name)}</span><span class="changed" hidden>changed</span></label>
    ${inputHtml(name, prop, t)}
    <div class="hint" id="h-${name}">${esc(prop.description || "")} <span class="range">${range ? `${esc(range)} · ` : ""}default ${esc(fmtDefault(prop.default))}</span> <span class="relevance"></span></div>
    <div class="field-error" id="e-${name}" role="alert"></div>
  </div>`;
}

function sameValue(a, b) {
  if (Array.isArray(a) || Array.isArray(b)) return JSON.stringify(a) === JSON.stringify(b);
  return a === b;
}

export async function mount(el, ctx) {
  el.innerHTML = `<p class="loading">Loading the config schema…</p>`;
  let schema;
  try {
    schema = await getSchema();
  } catch (err) {
    el.innerHTML = errorBox(errorMessage(err), "The form is built from <code>GET /api/schema</code>; check that the server is up, then reload.");
    return () => {};
  }
  const props = schema.properties || {};
  const serverDefaults = schema.defaults || {};
  for (const [k, v] of Object.entries(serverDefaults)) if (props[k] && props[k].default === undefined) props[k].default = v;
  const known = new Set(Object.keys(props));
  const placed = new Set();
  const groups = GROUPS.map((g) => ({ ...g, fields: g.fields.filter((f) => known.has(f) && !placed.has(f) && placed.add(f)) })).filter((g) => g.fields.length);
  const rest = Object.keys(props).filter((f) => !placed.has(f));
  if (rest.length) groups.push({ title: "Other", open: true, fields: rest });

  const enumOf = (k) => props[k]?.enum || [];
  const gridHtml = GRID_DIMS.filter((d) => known.has(d.key)).map((d) => {
    let input;
    if (d.kind === "checks") {
      input = `<div class="checks" role="group" aria-label="${esc(d.label)}">${enumOf(d.key).map((v) => `<label><input type="checkbox" name="grid-${d.key}" value="${esc(v)}"> ${esc(v)}</label>`).join("")}</div>`;
    } else {
      input = `<input id="g-${d.key}" type="text" name="grid-${d.key}" placeholder="${esc(d.placeholder || "")}" autocomplete="off">`;
    }
    return `<div class="field" data-grid="${d.key}"><label for="g-${d.key}"><span>${esc(d.label)} <span class="fname muted">${d.key}</span></span></label>${input}<div class="hint">${esc(d.help || "Tick none to keep the base value.")}</div><div class="field-error" id="ge-${d.key}" role="alert"></div></div>`;
  }).join("");

  el.innerHTML = `
  <div class="page-head">
    <div><h1>New run / sweep</h1><p class="muted">Every field of <code>TrainConfig</code>, with its default. Values are validated by the API.</p></div>
    <div class="page-actions">
      <div class="mode-switch" role="group" aria-label="Mode">
        <button type="button" data-mode="single" aria-pressed="true">Single run</button>
        <button type="button" data-mode="sweep" aria-pressed="false">Sweep</button>
      </div>
    </div>
  </div>
  <form id="run-form" class="form-layout" novalidate>
    <div class="form-main">
      <div class="card card-pad presets-card"><div class="section-title"><h2>Presets</h2><span class="muted small">fill the form; edit anything afterwards</span></div>
        <div class="presets">
          <button type="button" class="btn btn-sm" data-preset="defaults" title="Every field back to its default">Defaults</button>
          ${Object.entries(PRESETS).map(([k, p]) => `<button type="button" class="btn btn-sm" data-preset="${k}" title="${esc(p.title)}">${esc(p.label)}</button>`).join("")}
        </div></div>
      <fieldset class="group sweep-only" id="sweep-panel" hidden>
        <legend>Sweep grid</legend>
        <p class="group-desc">Every combination of the values below is queued as one run; other fields come from the base config underneath.</p>
        <div class="sweep-grid">${gridHtml}</div>
      </fieldset>
      ${groups.map((g, gi) => `<details class="group" ${g.open ? "open" : ""} data-group="${gi}"><summary><span class="group-title">${esc(g.title)}</span><span class="muted small">${g.fields.length} field${g.fields.length === 1 ? "" : "s"}</span></summary>${g.desc ? `<p class="group-desc">${esc(g.desc)}</p>` : ""}<div class="fields">${g.fields.map((f) => fieldHtml(f, props[f])).join("")}</div></details>`).join("")}
    </div>
    <aside class="form-side">
      <div class="card card-pad">
        <div class="field"><label for="run-name">Name <span class="muted small">optional</span></label><input id="run-name" name="__name" type="text" placeholder="auto: task/critic/p/seed"></div>
        <div class="field" style="margin-top:10px"><label for="run-tags">Tags <span class="muted small">comma separated</span></label><input id="run-tags" name="__tags" type="text" placeholder="paper, fig4"></div>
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
    </aside>
  </form>`;

  const form = el.querySelector("#run-form");
  const submitBtn = el.querySelector("#submit-btn");
  const formError = el.querySelector("#form-error");
  let mode = ctx.query.get("mode") === "sweep" ? "sweep" : "single";
  let previewAbort = null;

  // ---------------- reading / writing values ----------------
  function getField(name) {
    const prop = props[name];
    const t = describeType(prop);
    if (t.kind === "tuple") {
      const ins = form.querySelectorAll(`[data-field="${name}"]`);
      return [...ins].map((i) => (i.value === "" ? null : Number(i.value)));
    }
    const input = form.elements[name];
    if (!input) return prop.default;
    if (t.kind === "boolean") return input.checked;
    if (t.kind === "enum") return input.value === "" && t.nullable ? null : input.value;
    if (t.kind === "integer" || t.kind === "number") {
      if (input.validity && input.validity.badInput) return NaN; // text that is not a number
      if (input.value.trim() === "") return t.nullable ? null : "";
      return Number(input.value);
    }
    return input.value;
  }
  function setField(name, value) {
    const prop = props[name];
    if (!prop) return;
    const t = describeType(prop);
    if (t.kind === "tuple") {
      form.querySelectorAll(`[data-field="${name}"]`).forEach((i, k) => { i.value = Array.isArray(value) ? value[k] ?? "" : ""; });
      return;
    }
    const input = form.elements[name];
    if (!input) return;
    if (t.kind === "boolean") input.checked = !!value;
    else input.value = value === null || value === undefined ? "" : String(value);
  }
  /** Only fields that differ from the defaults (+ task, critic): keeps the API's own defaulting (e.g. goal_selection for nn). */
  function readConfig() {
    const cfg = {};
    const bad = {};
    for (const name of Object.keys(props)) {
      const v = getField(name);
      const t = describeType(props[name]);
      if ((t.kind === "integer" || t.kind === "number") && (v === "" || Number.isNaN(v))) {
        bad[name] = Number.isNaN(v) ? "Not a number" : "A value is required";
        continue;
      }
      if (t.kind === "tuple" && v.some((x) => x === null || Number.isNaN(x))) { bad[name] = "Fill in every component"; continue; }
      if (name === "task" || name === "critic" || !sameValue(v, props[name].default)) cfg[name] = v;
    }
    return { cfg, bad };
  }

  function readGrid() {
    const grid = {};
    const errs = {};
    for (const d of GRID_DIMS) {
      if (!known.has(d.key)) continue;
      try {
        let vals;
        if (d.kind === "checks") vals = [...form.querySelectorAll(`input[name="grid-${d.key}"]:checked`)].map((i) => i.value);
        else if (d.kind === "intlist") vals = parseIntList(form.elements[`grid-${d.key}`].value);
        else vals = parseFloatList(form.elements[`grid-${d.key}`].value);
        if (vals.length) grid[d.key] = vals;
      } catch (e) { errs[d.key] = e.message; }
    }
    return { grid, errs };
  }

  function readMeta() {
    const name = form.elements.__name.value.trim() || null;
    const tags = form.elements.__tags.value.split(",").map((s) => s.trim()).filter(Boolean);
    return { name, tags };
  }

  // ---------------- errors ----------------
  function clearErrors() {
    for (const f of form.querySelectorAll(".field.has-error")) f.classList.remove("has-error");
    for (const e of form.querySelectorAll(".field-error")) e.textContent = "";
    for (const i of form.querySelectorAll("[aria-invalid]")) i.removeAttribute("aria-invalid");
    formError.hidden = true;
    formError.textContent = "";
  }
  function showFieldError(name, msg, { grid = false } = {}) {
    const box = grid ? form.querySelector(`[data-grid="${name}"]`) : form.querySelector(`.field[data-name="${name}"]`);
    if (!box) return false;
    box.classList.add("has-error");
    const e = box.querySelector(".field-error");
    e.textContent = msg;
    for (const i of box.querySelectorAll("input, select")) i.setAttribute("aria-invalid", "true");
    const det = box.closest("details");
    if (det) det.open = true;
    return box;
  }
  function applyErrors(fieldErrors, grid) {
    let first = null;
    const shown = [];
    for (const [key, msg] of Object.entries(fieldErrors)) {
      if (key.startsWith("grid.")) continue;
      const inGrid = mode === "sweep" && (grid && grid[key] !== undefined || fieldErrors[`grid.${key}`] !== undefined) && form.querySelector(`[data-grid="${key}"]`);
      const box = showFieldError(key, msg, { grid: !!inGrid });
      if (box) { shown.push(key); if (!first) first = box; }
    }
    return { first, shown };
  }

  // ---------------- live UI state ----------------
  const changedList = el.querySelector("#changed-list");
  function refresh() {
    const { cfg } = readConfig();
    const current = {};
    for (const name of Object.keys(props)) current[name] = getField(name);
    const items = [];
    for (const name of Object.keys(props)) {
      const box = form.querySelector(`.field[data-name="${name}"]`);
      if (!box) continue;
      const changed = !sameValue(current[name], props[name].default) && !(current[name] === "" && props[name].default === null);
      box.querySelector(".changed").hidden = !changed;
      if (changed) items.push(`<li><span>${esc(name)}</span><span>${esc(fmtDefault(current[name]))}</span></li>`);
      const rel = RELEVANCE[name] ? RELEVANCE[name](current) : true;
      box.classList.toggle("disabled", rel !== true);
      box.querySelector(".relevance").textContent = rel === true ? "" : `(${rel})`;
    }
    changedList.innerHTML = items.length ? items.join("") : `<li class="muted">nothing — paper defaults</li>`;
    if (mode === "sweep") refreshCount();
    return cfg;
  }

  const countEl = el.querySelector("#sweep-count");
  const countLabel = el.querySelector("#sweep-count-label");
  const serverEl = el.querySelector("#sweep-server");
  function refreshCount() {
    const { grid, errs } = readGrid();
    for (const d of GRID_DIMS) {
      const box = form.querySelector(`[data-grid="${d.key}"]`);
      if (!box) continue;
      const e = box.querySelector(".field-error");
      if (errs[d.key]) { box.classList.add("has-error"); e.textContent = errs[d.key]; }
      else if (box.dataset.localError) { box.classList.remove("has-error"); e.textContent = ""; }
      box.dataset.localError = errs[d.key] ? "1" : "";
    }
    // base fields overridden by a grid dimension
    for (const d of GRID_DIMS) {
      const f = form.querySelector(`.field[data-name="${d.key}"]`);
      if (f) f.classList.toggle("overridden", !!grid[d.key]);
      if (f) f.querySelector(".relevance").textContent = grid[d.key] ? "(set by the sweep grid)" : f.querySelector(".relevance").textContent;
    }
    const n = Object.values(grid).reduce((acc, v) => acc * v.length, 1);
    countEl.textContent = Object.keys(errs).length ? "–" : String(n);
    countLabel.textContent = n === 1 ? "run" : "runs";
    submitBtn.textContent = `Launch sweep (${n} run${n === 1 ? "" : "s"})`;
    if (!Object.keys(errs).length) preview();
    return n;
  }
  const preview = debounce(async () => {
    if (mode !== "sweep") return;
    const { cfg } = readConfig();
    const { grid } = readGrid();
    if (previewAbort) previewAbort.abort();
    previewAbort = new AbortController();
    serverEl.textContent = "checking with the server…";
    serverEl.className = "server";
    try {
      const res = await api("/api/sweeps/preview", { method: "POST", body: { base: cfg, grid, ...readMeta() }, signal: previewAbort.signal, knownFields: known });
      const count = res?.count;
      serverEl.textContent = Number.isFinite(count) ? `server: ${count} valid combination${count === 1 ? "" : "s"}` : "";
      if (Number.isFinite(count)) countEl.textContent = String(count);
    } catch (err) {
      if (err.name === "AbortError") return;
      serverEl.className = "server field-error";
      serverEl.textContent = err.status === 404 || err.status === 405 ? "(server preview unavailable; local count shown)" : errorMessage(err);
    }
  }, 350);

  function setMode(m) {
    mode = m;
    for (const b of el.querySelectorAll("[data-mode]")) b.setAttribute("aria-pressed", String(b.dataset.mode === m));
    for (const s of el.querySelectorAll(".sweep-only")) s.hidden = m !== "sweep";
    submitBtn.textContent = m === "sweep" ? "Launch sweep" : "Launch run";
    const qs = new URLSearchParams(); if (m === "sweep") qs.set("mode", "sweep");
    ctx.replaceQuery(qs);
    clearErrors();
    refresh();
  }
  el.querySelectorAll("[data-mode]").forEach((b) => b.addEventListener("click", () => setMode(b.dataset.mode)));

  function applyPreset(key) {
    for (const name of Object.keys(props)) setField(name, props[name].default);
    const preset = PRESETS[key];
    if (key !== "defaults" && preset) for (const [k, v] of Object.entries(preset.values)) setField(k, v);
    // sweep presets also fill the grid and switch to sweep mode
    for (const i of form.querySelectorAll("[name^='grid-']")) { if (i.type === "checkbox") i.checked = false; else i.value = ""; }
    if (preset && preset.grid) {
      for (const [k, v] of Object.entries(preset.grid)) {
        if (Array.isArray(v)) for (const val of v) { const cb = form.querySelector(`input[name="grid-${k}"][value="${val}"]`); if (cb) cb.checked = true; }
        else if (form.elements[`grid-${k}`]) form.elements[`grid-${k}`].value = v;
      }
      if (mode !== "sweep") { setMode("sweep"); return; }
    }
    clearErrors();
    refresh();
  }
  el.querySelectorAll("[data-preset]").forEach((b) => b.addEventListener("click", () => applyPreset(b.dataset.preset)));

  form.addEventListener("input", (e) => {
    const box = e.target.closest(".field");
    if (box && box.classList.contains("has-error")) {
      box.classList.remove("has-error");
      box.querySelector(".field-error").textContent = "";
      e.target.removeAttribute("aria-invalid");
    }
    refresh();
  });
  form.addEventListener("change", refresh);

  // ---------------- submit ----------------
  form.addEventListener("submit", async (e) => {
    e.preventDefault();
    clearErrors();
    const { cfg, bad } = readConfig();
    if (Object.keys(bad).length) {
      const { first } = applyErrors(bad, null);
      formError.hidden = false;
      formError.textContent = "Fix the highlighted fields.";
      if (first) first.querySelector("input, select")?.focus();
      return;
    }
    const meta = readMeta();
    let grid = null;
    if (mode === "sweep") {
      const g = readGrid();
      if (Object.keys(g.errs).length) { formError.hidden = false; formError.textContent = "Fix the sweep grid inputs."; refreshCount(); return; }
      grid = g.grid;
    }
    submitBtn.disabled = true;
    const label = submitBtn.textContent;
    submitBtn.textContent = "Submitting…";
    try {
      if (mode === "single") {
        const res = await api("/api/runs", { method: "POST", body: { config: cfg, tags: meta.tags, name: meta.name }, knownFields: known });
        const run = res?.runs?.[0] || res?.run || res;
        toast(`Run #${run?.id ?? "?"} queued`, "ok");
        location.hash = run?.id !== undefined ? `#/runs/${run.id}` : "#/runs";
      } else {
        const res = await api("/api/sweeps", { method: "POST", body: { base: cfg, grid, name: meta.name, tags: meta.tags }, knownFields: known });
        const n = res?.runs?.length ?? 0;
        const sid = res?.sweep?.id;
        toast(`Sweep${sid !== undefined ? ` #${sid}` : ""} queued: ${n} run${n === 1 ? "" : "s"}`, "ok");
        location.hash = sid !== undefined ? `#/runs?sweep=${sid}` : "#/runs";
      }
    } catch (err) {
      const { first, shown } = applyErrors(err.fieldErrors || {}, grid);
      formError.hidden = false;
      formError.textContent = shown.length
        ? `${err.status === 422 ? "The API rejected" : "Error in"} ${shown.map((s) => `“${s}”`).join(", ")}:\n${errorMessage(err)}`
        : errorMessage(err);
      if (first) {
        first.scrollIntoView({ block: "center", behavior: "instant" });
        first.querySelector("input, select")?.focus({ preventScroll: true });
      }
    } finally {
      submitBtn.disabled = false;
      submitBtn.textContent = label;
    }
  });

  // prefill: #/new?from=<run id> clones a run's config; ?preset=tiny
  const from = ctx.query.get("from");
  if (from) {
    try {
      const run = await api(`/api/runs/${encodeURIComponent(from)}`);
      for (const [k, v] of Object.entries(run.config || {})) setField(k, v);
      form.elements.__tags.value = (run.tags || []).join(", ");
      toast(`Form filled from run #${from}`, "info", 3000);
    } catch (err) {
      toast(`Could not load run #${from}: ${errorMessage(err)}`, "error");
    }
  } else if (ctx.query.get("preset") && PRESETS[ctx.query.get("preset")]) {
    applyPreset(ctx.query.get("preset"));
  }
  setMode(mode);

  return () => { preview.cancel(); if (previewAbort) previewAbort.abort(); };
}
