// What the server says about runs (GET /api/schema: `run_statuses`), loaded once
// before the first view so every view reads the same status sets.
import { getSchema } from "./api.js";

const EMPTY = { all: [], active: [], finished: [], cancellable: [], retryable: [] };
let statuses = EMPTY;

export async function loadContract() {
  try {
    const schema = await getSchema();
    statuses = { ...EMPTY, ...(schema.run_statuses || {}) };
  } catch {
    statuses = EMPTY; // the view shows the server error itself
  }
}

/** Every status, in lifecycle order. */
export const allStatuses = () => statuses.all;
export const isActive = (s) => statuses.active.includes(s);
export const isFinished = (s) => statuses.finished.includes(s);
export const canCancel = (s) => statuses.cancellable.includes(s);
export const canRetry = (s) => statuses.retryable.includes(s);
