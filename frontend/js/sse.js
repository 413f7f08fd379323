// Live updates: one stream of /api/events shared by every view.
// `event: run` carries a run object. Read with fetch rather than EventSource
// because EventSource cannot send the API token, which every /api read needs
// when the server has one; the stream sends the last event id back on
// reconnect (Last-Event-ID), as EventSource would, and reconnects with backoff.
import { getToken } from "./api.js";

const listeners = new Set();
const deleteListeners = new Set();
const statusListeners = new Set();
let controller = null;
let lastId = null;
let retryMs = 1000;
let retryTimer = null;
let state = "connecting";

function setState(s) {
  if (s === state) return;
  state = s;
  for (const fn of statusListeners) {
    try {
      fn(s);
    } catch (e) {
      console.error(e);
    }
  }
}

function dispatch(run) {
  for (const fn of listeners) {
    try {
      fn(run);
    } catch (e) {
      console.error("sse listener", e);
    }
  }
}

function fire(event, data) {
  let msg;
  try {
    msg = JSON.parse(data);
  } catch {
    return;
  }
  if (event === "run") {
    if (msg && typeof msg === "object" && msg.id !== undefined) dispatch(msg);
  } else if (event === "run_deleted") {
    for (const fn of deleteListeners) {
      try {
        fn(msg.id);
      } catch (e) {
        console.error(e);
      }
    }
  }
}

/** Parse a text/event-stream body (the WHATWG "server-sent events" rules) until it ends. */
async function readEvents(body) {
  const reader = body.pipeThrough(new TextDecoderStream()).getReader();
  let buf = "";
  let event = "message";
  let data = [];
  const line = (text) => {
    if (text === "") {
      if (data.length) fire(event, data.join("\n"));
      event = "message";
      data = [];
      return;
    }
    if (text.startsWith(":")) return; // a comment (the server's "connected")
    const colon = text.indexOf(":");
    const field = colon < 0 ? text : text.slice(0, colon);
    let value = colon < 0 ? "" : text.slice(colon + 1);
    if (value.startsWith(" ")) value = value.slice(1);
    if (field === "event") event = value;
    else if (field === "data") data.push(value);
    else if (field === "id" && !value.includes("\0")) lastId = value;
  };
  for (;;) {
    const { value, done } = await reader.read();
    if (done) return;
    buf += value;
    for (;;) {
      const nl = buf.search(/[\r\n]/);
      if (nl < 0 || (buf[nl] === "\r" && nl === buf.length - 1)) break; // "\r\n" may be split
      const skip = buf[nl] === "\r" && buf[nl + 1] === "\n" ? 2 : 1;
      line(buf.slice(0, nl));
      buf = buf.slice(nl + skip);
    }
  }
}

async function connect() {
  clearTimeout(retryTimer);
  if (controller) controller.abort();
  const ctl = new AbortController();
  controller = ctl;
  setState("connecting");
  const headers = { Accept: "text/event-stream" };
  const token = getToken();
  if (token) headers.Authorization = `Bearer ${token}`;
  if (lastId !== null) headers["Last-Event-ID"] = lastId;
  try {
    const res = await fetch("/api/events", { headers, signal: ctl.signal, cache: "no-store" });
    if (!res.ok || !res.body) throw new Error(`HTTP ${res.status}`);
    retryMs = 1000;
    setState("live");
    await readEvents(res.body);
  } catch {
    /* dropped, refused or replaced: handled below */
  }
  if (controller !== ctl) return; // replaced by a newer connection
  controller = null;
  setState("offline");
  scheduleReconnect();
}

function scheduleReconnect() {
  clearTimeout(retryTimer);
  retryTimer = setTimeout(connect, retryMs);
  retryMs = Math.min(retryMs * 2, 15000);
}

let started = false;

/** Start the shared connection (idempotent). */
export function startEvents() {
  if (started) return;
  started = true;
  connect();
  // a page coming back from the background reconnects at once
  document.addEventListener("visibilitychange", () => {
    if (document.visibilityState === "visible" && state === "offline") connect();
  });
}

/** Reconnect now (the API token changed). */
export function restartEvents() {
  if (started) connect();
}

/** Subscribe to run updates; returns an unsubscribe function. */
export function onRun(fn) {
  listeners.add(fn);
  return () => listeners.delete(fn);
}

/** Subscribe to run deletions (`event: run_deleted`, data {id}); returns an unsubscribe function. */
export function onRunDeleted(fn) {
  deleteListeners.add(fn);
  return () => deleteListeners.delete(fn);
}

/** Subscribe to connection state ("connecting" | "live" | "offline"). */
export function onStatus(fn) {
  statusListeners.add(fn);
  fn(state);
  return () => statusListeners.delete(fn);
}

export function eventsState() {
  return state;
}
