// What the server says about runs (GET /api/schema: `run_statuses`), loaded before a
// view mounts (again on the next navigation if the server could not be reached).
import { getSchema } from "./api.js";

const EMPTY = { all: [], active: [], finished: [], cancellable: [], retryable: [] };
let statuses = EMPTY;
let loaded = false;

export async function loadContract() {
  if (loaded) return;
  try {
    const schema = await getSchema();
    statuses = { ...EMPTY, ...(schema.run_statuses || {}) };
    loaded = true;
  } catch {
    // the view shows the server error itself
  }
}

/** Every status, in lifecycle order. */
export const allStatuses = () => statuses.all;
export const isActive = (s) => statuses.active.includes(s);
export const canCancel = (s) => statuses.cancellable.includes(s);
export const canRetry = (s) => statuses.retryable.includes(s);
