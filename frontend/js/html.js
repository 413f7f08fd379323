// HTML templates that escape by default: `html` interpolates every value escaped,
// except values that are themselves `html` results (or `raw(...)`), so API data
// can never become markup by accident.
import { esc } from "./util.js";

class Safe {
  constructor(text) {
    this.text = text;
  }
  toString() {
    return this.text;
  }
}

/** Mark trusted markup (built by this code, never API data). */
export const raw = (text) => new Safe(String(text ?? ""));

const NEEDS_ESCAPE = /[&<>"']/;

function part(v) {
  if (typeof v === "number") return String(v);
  if (typeof v === "string") return NEEDS_ESCAPE.test(v) ? esc(v) : v;
  if (v === null || v === undefined || v === false) return "";
  if (v instanceof Safe) return v.text;
  if (Array.isArray(v)) {
    let out = "";
    for (const x of v) out += part(x);
    return out;
  }
  return esc(v);
}

// Templates may be split over lines for reading: a line break next to a tag
// boundary disappears, any other one becomes one space (as if written on one line).
const squash = (s) =>
  /^\s*\n\s*$/.test(s)
    ? ""
    : s
        .replace(/>\s*\n\s*/g, ">")
        .replace(/\s*\n\s*</g, "<")
        .replace(/\s*\n\s*/g, " ");

const cache = new WeakMap();

/** Tagged template: html`<b>${name}</b>` -> Safe markup with `name` escaped. */
export function html(strings, ...values) {
  let parts = cache.get(strings);
  if (!parts) {
    parts = strings.map(squash);
    cache.set(strings, parts);
  }
  let out = parts[0];
  for (let i = 0; i < values.length; i++) out += part(values[i]) + parts[i + 1];
  return new Safe(out);
}

/** An optional attribute: nothing for null/undefined/false, ` name` for true, else ` name="value"`. */
export function attr(name, value) {
  if (value === null || value === undefined || value === false) return raw("");
  if (value === true) return raw(` ${name}`);
  return raw(` ${name}="${esc(value)}"`);
}

/** `html` only when `cond`, else nothing. */
export const when = (cond, fn) => (cond ? fn() : "");

/** Plural suffix: `run${s(n)}`. */
export const s = (n) => (n === 1 ? "" : "s");

/** Set an element's markup; skipped when unchanged (keeps focus and hover state). */
export function setHtml(node, markup) {
  if (!node) return;
  const text = part(markup);
  if (node.__html === text) return;
  node.__html = text;
  node.innerHTML = text;
}
