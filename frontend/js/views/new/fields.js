// Form fields generated from TrainConfig's JSON schema: one input per property,
// grouped in sections, each with its description, range and default.
import { attr, html, raw, when } from "../../html.js";
import { fmtNum } from "../../util.js";

// Which section a field sits in and which critics or tasks it applies to come from the
// schema (TrainConfig's `x-groups`, and each field's `x-group`, `x-critics`, `x-tasks`).
// Fields naming no known section land in "Other", so the form still shows every property.

const list = (xs) => xs.join(" / ");

/** Whether a field matters for the current values by its schema metadata: true, or why not. */
export function relevance(prop, current) {
  const critics = prop["x-critics"];
  if (critics && !critics.includes(current.critic)) return `used by ${list(critics)}`;
  const tasks = prop["x-tasks"];
  if (tasks && !tasks.includes(current.task)) return `tasks ${list(tasks)} only`;
  return true;
}

function kindOf(p) {
  if (p.enum) return "enum";
  if (p.type === "array") return "tuple";
  if (["integer", "number", "boolean"].includes(p.type)) return p.type;
  return "string";
}

/** {kind, nullable, sub}: `sub` is the schema part carrying enum/bounds (inside anyOf for optional fields). */
export function describeType(prop) {
  if (!prop.enum && prop.anyOf) {
    const nonNull = prop.anyOf.filter((p) => p.type !== "null");
    if (nonNull.length === 1) return { kind: kindOf(nonNull[0]), nullable: true, sub: nonNull[0] };
  }
  // a null default means "let the model decide" (e.g. goal_selection: argmax, uniform for nn)
  return { kind: kindOf(prop), nullable: prop.default === null, sub: prop };
}

const isNumber = (t) => t.kind === "integer" || t.kind === "number";

function rangeText(sub, kind) {
  let lo = "";
  if (sub.minimum !== undefined) lo = `${fmtNum(sub.minimum)} ≤ `;
  else if (sub.exclusiveMinimum !== undefined) lo = `${fmtNum(sub.exclusiveMinimum)} < `;
  let hi = "";
  if (sub.maximum !== undefined) hi = ` ≤ ${fmtNum(sub.maximum)}`;
  else if (sub.exclusiveMaximum !== undefined) hi = ` < ${fmtNum(sub.exclusiveMaximum)}`;
  if (!lo && !hi) return "";
  return `${lo}${kind === "integer" ? "n" : "x"}${hi}`;
}

export function fmtDefault(v) {
  if (v === null || v === undefined) return "auto";
  if (Array.isArray(v)) return `(${v.join(", ")})`;
  return typeof v === "number" ? fmtNum(v, 6) : String(v);
}

export function sameValue(a, b) {
  if (Array.isArray(a) || Array.isArray(b)) return JSON.stringify(a) === JSON.stringify(b);
  return a === b;
}

function enumInput(id, name, t, def) {
  const auto = html`<option value=""${attr("selected", def === null || def === undefined)}>auto (default)</option>`;
  return html`<select id="${id}" name="${name}" data-field="${name}">${when(t.nullable, () => auto)}
    ${t.sub.enum.map((v) => html`<option value="${v}"${attr("selected", v === def)}>${v}</option>`)}</select>`;
}

function tupleInput(id, name, t, def) {
  const n =
    (t.sub.prefixItems || []).length || t.sub.minItems || (Array.isArray(def) ? def.length : 3);
  const labels = n === 3 ? ["x", "y", "z"] : [];
  const inputs = [];
  for (let i = 0; i < n; i++) {
    inputs.push(html`<input id="${i === 0 ? id : `${id}-${i}`}" type="number" step="any" name="${name}.${i}"
      data-field="${name}" data-index="${i}" value="${Array.isArray(def) ? def[i] : ""}"
      aria-label="${name} ${labels[i] || i}" placeholder="${labels[i] || ""}">`);
  }
  return html`<div class="tuple" role="group" aria-labelledby="l-${name}">${inputs}</div>`;
}

function numberInput(id, name, t, def) {
  const { sub } = t;
  const int = t.kind === "integer";
  const min = sub.minimum ?? sub.exclusiveMinimum;
  const max = sub.maximum ?? sub.exclusiveMaximum;
  // integers: an exclusive bound is the next integer inside
  const lo = min !== undefined && int && sub.minimum === undefined ? min + 1 : min;
  const hi = max !== undefined && int && sub.maximum === undefined ? max - 1 : max;
  return html`<input id="${id}" type="number" inputmode="${int ? "numeric" : "decimal"}" name="${name}"
    data-field="${name}"${attr("min", lo)}${attr("max", hi)} step="${int ? 1 : "any"}"
    value="${def ?? ""}"${attr("placeholder", t.nullable ? "auto" : null)}>`;
}

function inputHtml(name, prop, t) {
  const id = `f-${name}`;
  const def = prop.default;
  if (t.kind === "enum") return enumInput(id, name, t, def);
  if (t.kind === "boolean") {
    return html`<input id="${id}" type="checkbox" name="${name}" data-field="${name}"${attr("checked", !!def)}>`;
  }
  if (t.kind === "tuple") return tupleInput(id, name, t, def);
  if (isNumber(t)) return numberInput(id, name, t, def);
  return html`<input id="${id}" type="text" name="${name}" data-field="${name}" value="${def ?? ""}">`;
}

function fieldHtml(name, prop) {
  const t = describeType(prop);
  const range = isNumber(t) ? rangeText(t.sub, t.kind) : "";
  return html`<div class="field" data-name="${name}">
    <label id="l-${name}" for="f-${name}"><span class="fname">${name}</span>
      <span class="changed" hidden>changed</span></label>
    ${inputHtml(name, prop, t)}
    <div class="hint" id="h-${name}">${prop.description || ""} <span class="range">${range ? `${range} · ` : ""}default
      ${fmtDefault(prop.default)}</span> <span class="relevance"></span></div>
    <div class="field-error" id="e-${name}" role="alert"></div>
  </div>`;
}

/** Sections of fields: the schema's groups in order, then "Other" for fields naming none. */
export function groupsHtml(props, sections) {
  const groups = (sections || []).map((g) => ({
    ...g,
    fields: Object.keys(props).filter((f) => props[f]["x-group"] === g.id),
  }));
  const placed = new Set(groups.flatMap((g) => g.fields));
  const rest = Object.keys(props).filter((f) => !placed.has(f));
  if (rest.length) groups.push({ title: "Other", open: true, fields: rest });
  return groups
    .filter((g) => g.fields.length)
    .map(
      (g, gi) => html`<details class="group"${attr("open", g.open)} data-group="${gi}">
        <summary><span class="group-title">${g.title}</span>
          <span class="muted small">${g.fields.length} field${g.fields.length === 1 ? "" : "s"}</span></summary>
        ${when(g.desc, () => html`<p class="group-desc">${g.desc}</p>`)}
        <div class="fields">${raw(g.fields.map((f) => fieldHtml(f, props[f]).text).join(""))}</div></details>`,
    );
}
