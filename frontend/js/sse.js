// Live updates: one EventSource on /api/events shared by every view.
// `event: run` carries a run object. Reconnects with backoff when the
// connection is closed (EventSource retries on its own only while the
// server answers; a CLOSED source is replaced here).

const listeners = new Set();
const deleteListeners = new Set();
const statusListeners = new Set();
let source = null;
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

function connect() {
  clearTimeout(retryTimer);
  if (source) {
    try {
      source.close();
    } catch {
      /* ignore */
    }
  }
  setState("connecting");
  let es;
  try {
    es = new EventSource("/api/events");
  } catch (_e) {
    scheduleReconnect();
    return;
  }
  source = es;
  es.onopen = () => {
    retryMs = 1000;
    setState("live");
  };
  es.addEventListener("run", (ev) => {
    let run;
    try {
      run = JSON.parse(ev.data);
    } catch {
      return;
    }
    if (run && typeof run === "object" && run.id !== undefined) dispatch(run);
  });
  es.addEventListener("run_deleted", (ev) => {
    let msg;
    try {
      msg = JSON.parse(ev.data);
    } catch {
      return;
    }
    for (const fn of deleteListeners) {
      try {
        fn(msg.id);
      } catch (e) {
        console.error(e);
      }
    }
  });
  es.onerror = () => {
    if (es.readyState === EventSource.CLOSED) {
      setState("offline");
      scheduleReconnect();
    } else setState("connecting");
  };
}

function scheduleReconnect() {
  clearTimeout(retryTimer);
  retryTimer = setTimeout(connect, retryMs);
  retryMs = Math.min(retryMs * 2, 15000);
}

/** Start the shared connection (idempotent). */
export function startEvents() {
  if (!source) connect();
  // a page coming back from the background reconnects at once
  document.addEventListener("visibilitychange", () => {
    if (
      document.visibilityState === "visible" &&
      source &&
      source.readyState === EventSource.CLOSED
    )
      connect();
  });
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
