// Small fetch wrapper for the ugarl REST API (docs/api.md).
// Every failure becomes an ApiError with a readable `message`; FastAPI 422
// detail lists are also turned into a {field: message} map (`fieldErrors`).

const TOKEN_KEY = "ugarl.token";

export function getToken() {
  try {
    return localStorage.getItem(TOKEN_KEY) || "";
  } catch {
    return "";
  }
}

export function setToken(token) {
  try {
    if (token) localStorage.setItem(TOKEN_KEY, token);
    else localStorage.removeItem(TOKEN_KEY);
  } catch {
    /* private mode: ignore */
  }
}

export class ApiError extends Error {
  constructor(message, { status = 0, detail = null, fieldErrors = {}, path = "" } = {}) {
    super(message);
    this.name = "ApiError";
    this.status = status;
    this.detail = detail;
    this.fieldErrors = fieldErrors;
    this.path = path;
  }
}

const STATUS_TEXT = {
  400: "Bad request",
  401: "Not authorised: set the API token in Settings",
  403: "Forbidden: the API token was refused",
  404: "Not found",
  405: "Method not allowed",
  409: "Conflict",
  413: "Request too large",
  422: "Invalid input",
  500: "Server error",
  502: "Bad gateway",
  503: "Service unavailable",
};

/** Strip pydantic's "Value error, " prefix. */
function cleanMsg(msg) {
  return String(msg ?? "").replace(/^Value error,\s*/i, "");
}

/**
 * Turn a FastAPI/pydantic `detail` list into readable text and a field map.
 * `loc` is like ["body", "config", "dropout"] or ["body", "grid", "dropout", 0];
 * model-level errors have no field in `loc` but their message starts with
 * "field: ..." (worker/contract/config.py), which is used instead.
 */
export function parseDetail(detail, knownFields = null) {
  const fieldErrors = {};
  const lines = [];
  if (typeof detail === "string") return { message: detail, fieldErrors };
  if (!Array.isArray(detail)) {
    if (detail && typeof detail === "object") {
      const m = detail.message || detail.msg || JSON.stringify(detail);
      return { message: String(m), fieldErrors };
    }
    return { message: "", fieldErrors };
  }
  for (const item of detail) {
    if (!item || typeof item !== "object") {
      lines.push(String(item));
      continue;
    }
    const msg = cleanMsg(item.msg);
    const loc = Array.isArray(item.loc) ? item.loc : [];
    const names = loc.filter(
      (p) => typeof p === "string" && !["body", "query", "path", "header"].includes(p),
    );
    let field = null;
    // the last string element that names a known field, else the last string element
    for (let i = names.length - 1; i >= 0; i--) {
      if (!knownFields || knownFields.has(names[i])) {
        field = names[i];
        break;
      }
    }
    if (field && knownFields === null && ["config", "base", "grid"].includes(field)) field = null;
    if (!field) {
      const m = /^([a-z_][a-z0-9_]*)\s*:/i.exec(msg);
      if (m && (!knownFields || knownFields.has(m[1]))) field = m[1];
    }
    const where = names.length ? names.join(".") : field || "";
    lines.push(where ? `${where}: ${msg}` : msg);
    if (field) {
      const key = field;
      fieldErrors[key] = fieldErrors[key] ? `${fieldErrors[key]}; ${msg}` : msg;
      // remember which container the error came from (config/base vs grid)
      if (names.includes("grid")) fieldErrors[`grid.${key}`] = fieldErrors[key];
    }
  }
  return { message: lines.join("\n"), fieldErrors };
}

function buildUrl(path, query) {
  let url = path.startsWith("/") ? path : `/api/${path}`;
  if (query) {
    const qs = new URLSearchParams();
    for (const [k, v] of Object.entries(query)) {
      if (v === undefined || v === null || v === "") continue;
      qs.set(k, Array.isArray(v) ? v.join(",") : String(v));
    }
    const s = qs.toString();
    if (s) url += (url.includes("?") ? "&" : "?") + s;
  }
  return url;
}

/**
 * api("/api/runs", {query: {limit: 50}}) / api("/api/runs", {method: "POST", body: {...}}).
 * Returns parsed JSON (null for 204). Throws ApiError.
 */
export async function api(
  path,
  { method = "GET", body, query, signal, knownFields = null, raw = false } = {},
) {
  const url = buildUrl(path, query);
  const headers = { Accept: "application/json" };
  const token = getToken();
  if (token) headers.Authorization = `Bearer ${token}`;
  let payload;
  if (body !== undefined) {
    headers["Content-Type"] = "application/json";
    payload = JSON.stringify(body);
  }
  let res;
  try {
    res = await fetch(url, { method, headers, body: payload, signal });
  } catch (err) {
    if (err && err.name === "AbortError") throw err;
    throw new ApiError(`Cannot reach the server (${method} ${url}). Is \`ugarl serve\` running?`, {
      path: url,
    });
  }
  if (res.status === 204) return null;
  const ctype = res.headers.get("content-type") || "";
  let data = null;
  let text = "";
  if (raw && res.ok) return res;
  if (ctype.includes("json")) {
    try {
      data = await res.json();
    } catch {
      data = null;
    }
  } else {
    try {
      text = await res.text();
    } catch {
      text = "";
    }
  }
  if (!res.ok) {
    const base = STATUS_TEXT[res.status] || `HTTP ${res.status}`;
    let message = base;
    let fieldErrors = {};
    const detail = data && typeof data === "object" ? (data.detail ?? data.error ?? null) : null;
    if (detail !== null && detail !== undefined) {
      const parsed = parseDetail(detail, knownFields);
      fieldErrors = parsed.fieldErrors;
      if (parsed.message)
        message = res.status === 422 ? parsed.message : `${base}: ${parsed.message}`;
    } else if (text && text.length < 300 && !text.trim().startsWith("<")) {
      message = `${base}: ${text.trim()}`;
    }
    throw new ApiError(message, { status: res.status, detail, fieldErrors, path: url });
  }
  return data;
}

/** A readable message for anything thrown. */
export function errorMessage(err) {
  if (!err) return "Unknown error";
  if (err instanceof ApiError) return err.message;
  if (err.name === "AbortError") return "Request cancelled";
  return err.message || String(err);
}

/** `attachment; filename="run-1-episodes.csv"` -> the file name (or null). */
function attachmentName(disposition) {
  const m = /filename="?([^";]+)"?/i.exec(disposition || "");
  return m ? m[1] : null;
}

/**
 * Download links to the API (`<a href="/api/..." download>`) carry the token too:
 * a plain link cannot send it, so with a token the file is fetched and saved from a blob.
 */
export function installDownloads(root = document) {
  root.addEventListener("click", async (e) => {
    const a = e.target instanceof Element ? e.target.closest("a[download][href^='/api/']") : null;
    if (!a || !getToken() || e.button !== 0 || e.metaKey || e.ctrlKey || e.shiftKey) return;
    e.preventDefault();
    const href = a.getAttribute("href");
    const res = await api(href, { raw: true }); // errors reach the page's error toast
    const url = URL.createObjectURL(await res.blob());
    const save = document.createElement("a");
    save.href = url;
    save.download = attachmentName(res.headers.get("content-disposition")) || href.split("/").pop();
    document.body.appendChild(save);
    save.click();
    save.remove();
    setTimeout(() => URL.revokeObjectURL(url), 60_000);
  });
}

// --- tiny in-memory cache for GETs that never change (schema) ---------------
const cache = new Map();
export function cached(key, fn) {
  if (!cache.has(key)) {
    const p = fn().catch((e) => {
      cache.delete(key);
      throw e;
    });
    cache.set(key, p);
  }
  return cache.get(key);
}

export const getSchema = () => cached("schema", () => api("/api/schema"));
