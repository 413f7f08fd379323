// What the server says about runs and configs (GET /api/schema: `run_statuses`, TrainConfig's
// `x-task-sets` and `x-critic-sets`), loaded before a view mounts (again on the next
// navigation if the server could not be reached).
import { getSchema } from "./api.js";

const EMPTY = { all: [], active: [], finished: [], cancellable: [], retryable: [] };
let statuses = EMPTY;
let taskSets = { planar: [], obstacle: [] };
let criticSets = { uncertain: [] };
let loaded = false;

export async function loadContract() {
  if (loaded) return;
  try {
    const schema = await getSchema();
    statuses = { ...EMPTY, ...(schema.run_statuses || {}) };
    taskSets = { ...taskSets, ...(schema["x-task-sets"] || {}) };
    criticSets = { ...criticSets, ...(schema["x-critic-sets"] || {}) };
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
/** Tasks with the paper's obstacle (reward of eq. 10, collisions). */
export const isObstacleTask = (t) => taskSets.obstacle.includes(t);
/** The 2-D tasks: goals on a plane, one grid per training episode. */
export const isPlanarTask = (t) => taskSets.planar.includes(t);
/** Critics with a predictive variance (σ grids, uncertainty-based goals). */
export const hasUncertainty = (c) => criticSets.uncertain.includes(c);
export const uncertainCritics = () => criticSets.uncertain;
