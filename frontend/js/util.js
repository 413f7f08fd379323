// Shared helpers: escaping, formatting, DOM bits, toasts.
import { allStatuses } from "./contract.js";

const ESC = { "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" };
export const esc = (v) => String(v ?? "").replace(/[&<>"']/g, (c) => ESC[c]);

/** Parse an API timestamp; naive ISO strings are UTC. */
export function parseTime(s) {
  if (!s) return null;
  if (typeof s === "number") return s > 1e12 ? s : s * 1000;
  let t = String(s);
  if (/^\d{4}-\d\d-\d\d[T ]\d\d:\d\d(:\d\d(\.\d+)?)?$/.test(t)) t = `${t.replace(" ", "T")}Z`;
  const ms = Date.parse(t);
  return Number.isFinite(ms) ? ms : null;
}

export function fmtDuration(sec) {
  if (sec === null || sec === undefined || !Number.isFinite(sec) || sec < 0) return "–";
  sec = Math.round(sec);
  if (sec < 60) return `${sec}s`;
  const m = Math.floor(sec / 60),
    s = sec % 60;
  if (m < 60) return `${m}m ${String(s).padStart(2, "0")}s`;
  const h = Math.floor(m / 60),
    mm = m % 60;
  if (h < 48) return `${h}h ${String(mm).padStart(2, "0")}m`;
  return `${Math.floor(h / 24)}d ${h % 24}h`;
}

export function fmtNum(v, digits = 3) {
  if (v === null || v === undefined || v === "") return "–";
  if (typeof v !== "number") return String(v);
  if (!Number.isFinite(v)) return String(v);
  if (Number.isInteger(v))
    return Math.abs(v) >= 1e6 ? v.toExponential(2) : v.toLocaleString("en-US");
  const a = Math.abs(v);
  if (a !== 0 && (a < 1e-3 || a >= 1e6)) return v.toExponential(2);
  return String(Number(v.toPrecision(digits)));
}

export const fmtPct = (v) =>
  v === null || v === undefined || !Number.isFinite(v) ? "–" : `${(v * 100).toFixed(0)}%`;

export function fmtSteps(n) {
  if (!Number.isFinite(n)) return "–";
  if (n >= 1e6) return `${(n / 1e6).toFixed(n >= 1e7 ? 0 : 1)}M`;
  if (n >= 1e4) return `${(n / 1e3).toFixed(0)}k`;
  if (n >= 1e3) return `${(n / 1e3).toFixed(1)}k`;
  return String(n);
}

export function fmtTime(s) {
  const ms = parseTime(s);
  if (ms === null) return "–";
  return new Date(ms).toLocaleString(undefined, { dateStyle: "medium", timeStyle: "short" });
}

/** Seconds a run has been running (or ran). */
export function runElapsed(run, now = Date.now()) {
  const st = parseTime(run.started_at);
  if (st === null) return null;
  const end = parseTime(run.finished_at) ?? (run.status === "running" ? now : null);
  if (end === null) return null;
  return Math.max(0, (end - st) / 1000);
}

/** Fraction done in [0, 1] and the ETA in seconds (null when unknown). */
export function runProgress(run, now = Date.now()) {
  const total = Number(run.total_steps) || Number(run.config?.steps) || 0;
  const done = Number(run.env_steps) || 0;
  const frac = total > 0 ? Math.min(1, done / total) : 0;
  let eta = null;
  if (run.status === "running" && done > 0 && total > done) {
    const el = runElapsed(run, now);
    if (el && el > 0) eta = ((total - done) * el) / done;
  }
  if (run.status === "succeeded") return { frac: 1, eta: null, done, total };
  return { frac, eta, done, total };
}

export function statusBadge(status) {
  const s = allStatuses().includes(status) ? status : "unknown";
  return `<span class="badge badge-${s}" data-status="${esc(s)}">${esc(status ?? "unknown")}</span>`;
}

export function debounce(fn, ms) {
  let t = null;
  const d = (...args) => {
    clearTimeout(t);
    t = setTimeout(() => fn(...args), ms);
  };
  d.cancel = () => clearTimeout(t);
  return d;
}

/** Call fn at most once per `ms`, trailing call guaranteed. */
export function throttle(fn, ms) {
  let last = 0,
    timer = null;
  const t = () => {
    const now = Date.now();
    const wait = last + ms - now;
    if (wait <= 0) {
      last = now;
      fn();
    } else if (!timer)
      timer = setTimeout(() => {
        timer = null;
        last = Date.now();
        fn();
      }, wait);
  };
  t.cancel = () => {
    clearTimeout(timer);
    timer = null;
  };
  return t;
}

export function toast(message, kind = "info", ms = 5000) {
  const box = document.getElementById("toasts");
  if (!box) return;
  const el = document.createElement("div");
  el.className = `toast toast-${kind}`;
  el.setAttribute("role", kind === "error" ? "alert" : "status");
  el.textContent = message;
  const close = document.createElement("button");
  close.type = "button";
  close.className = "toast-close";
  close.setAttribute("aria-label", "Dismiss");
  close.textContent = "×";
  close.onclick = () => el.remove();
  el.appendChild(close);
  box.appendChild(el);
  setTimeout(() => el.remove(), ms);
}

export function errorBox(message, hint = "") {
  const more = hint ? `<p>${hint}</p>` : "";
  const head = `<div class="error-box" role="alert"><strong>Something went wrong.</strong>`;
  return `${head}<pre class="error-msg">${esc(message)}</pre>${more}</div>`;
}

export function emptyState(title, body) {
  const icon = `<div class="empty-icon" aria-hidden="true"></div>`;
  return `<div class="empty-state">${icon}<h2>${esc(title)}</h2>${body}</div>`;
}

/** Moving average over a trailing window (display only, one series). */
export function movingAverage(values, window) {
  const out = new Array(values.length);
  let sum = 0,
    n = 0;
  const q = [];
  for (let i = 0; i < values.length; i++) {
    const v = values[i];
    const ok = v !== null && v !== undefined && Number.isFinite(v);
    q.push(ok ? v : null);
    if (ok) {
      sum += v;
      n++;
    }
    if (q.length > window) {
      const old = q.shift();
      if (old !== null) {
        sum -= old;
        n--;
      }
    }
    out[i] = n ? sum / n : null;
  }
  return out;
}

export const PALETTE = [
  "#2563eb",
  "#dc2626",
  "#059669",
  "#d97706",
  "#7c3aed",
  "#0891b2",
  "#db2777",
  "#65a30d",
  "#475569",
  "#ea580c",
];

export function hexToRgba(hex, a) {
  const h = hex.replace("#", "");
  const n = parseInt(
    h.length === 3
      ? h
          .split("")
          .map((c) => c + c)
          .join("")
      : h,
    16,
  );
  return `rgba(${(n >> 16) & 255},${(n >> 8) & 255},${n & 255},${a})`;
}

/** Plotly config shared by every chart. */
export const PLOT_CONFIG = {
  displaylogo: false,
  responsive: true,
  modeBarButtonsToRemove: ["lasso2d", "select2d", "autoScale2d"],
};

export function baseLayout(extra = {}) {
  return {
    margin: { l: 52, r: 16, t: 32, b: 40 },
    paper_bgcolor: "rgba(0,0,0,0)",
    plot_bgcolor: "#ffffff",
    font: {
      family: "Inter, system-ui, -apple-system, Segoe UI, Roboto, sans-serif",
      size: 12,
      color: "#1f2937",
    },
    hovermode: "x unified",
    legend: { orientation: "h", y: -0.22, x: 0, font: { size: 11 } },
    xaxis: { gridcolor: "#eef0f4", zerolinecolor: "#d1d5db", automargin: true },
    yaxis: { gridcolor: "#eef0f4", zerolinecolor: "#d1d5db", automargin: true },
    ...extra,
  };
}

export const CONFIG_GROUP_FIELDS = [
  "critic",
  "dropout",
  "goal_selection",
  "ucb_rho",
  "task",
  "mc_samples",
  "ensemble_size",
  "n_candidates",
  "hidden",
  "layers",
  "lr_actor",
  "lr_critic",
  "batch_size",
  "her_k",
  "target_samples",
  "alpha1",
  "alpha2",
  "steps",
  "seed",
];

export function plotlyReady() {
  return typeof window.Plotly !== "undefined";
}
