// Reading and writing the form's config values (typed by the schema).
import { describeType, sameValue } from "./fields.js";

const isNumber = (t) => t.kind === "integer" || t.kind === "number";

export function getField(form, props, name) {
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
  if (isNumber(t)) {
    if (input.validity?.badInput) return Number.NaN; // text that is not a number
    if (input.value.trim() === "") return t.nullable ? null : "";
    return Number(input.value);
  }
  return input.value;
}

export function setField(form, props, name, value) {
  const prop = props[name];
  if (!prop) return;
  const t = describeType(prop);
  if (t.kind === "tuple") {
    form.querySelectorAll(`[data-field="${name}"]`).forEach((i, k) => {
      i.value = Array.isArray(value) ? (value[k] ?? "") : "";
    });
    return;
  }
  const input = form.elements[name];
  if (!input) return;
  if (t.kind === "boolean") input.checked = !!value;
  else input.value = value === null || value === undefined ? "" : String(value);
}

/**
 * Only fields that differ from the defaults (+ task, critic): keeps the API's own
 * defaulting (e.g. goal_selection for nn). `bad`: fields that cannot be sent at all.
 */
export function readConfig(form, props) {
  const cfg = {};
  const bad = {};
  for (const name of Object.keys(props)) {
    const v = getField(form, props, name);
    const t = describeType(props[name]);
    if (isNumber(t) && (v === "" || Number.isNaN(v))) {
      bad[name] = Number.isNaN(v) ? "Not a number" : "A value is required";
      continue;
    }
    if (t.kind === "tuple" && v.some((x) => x === null || Number.isNaN(x))) {
      bad[name] = "Fill in every component";
      continue;
    }
    if (name === "task" || name === "critic" || !sameValue(v, props[name].default)) cfg[name] = v;
  }
  return { cfg, bad };
}

export function readMeta(form) {
  const name = form.elements.__name.value.trim() || null;
  const tags = form.elements.__tags.value
    .split(",")
    .map((s) => s.trim())
    .filter(Boolean);
  return { name, tags };
}
