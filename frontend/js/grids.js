// Uncertainty grids: fetched once per run (GET /api/runs/{id}/grids?full=1),
// normalised, cached, with a fixed colour range over every grid of the run.
import { api } from "./api.js";

const cache = new Map(); // run id -> Promise<GridSet>

/** Normalise one grid record (`values`: JSON rows, null = NaN cell): z as rows of numbers or null. */
export function normaliseGrid(g) {
  let z = Array.isArray(g.values) ? g.values : [];
  const shape = g.shape || [z.length, (z[0] || []).length];
  if (z.length && !Array.isArray(z[0]) && shape) {
    // flat row-major list
    const [r, c] = shape;
    const rows = [];
    for (let i = 0; i < r; i++) rows.push(z.slice(i * c, (i + 1) * c));
    z = rows;
  }
  let lo = Infinity,
    hi = -Infinity;
  z = z.map((row) =>
    Array.from(row, (v) => {
      if (v === null || v === undefined || !Number.isFinite(v)) return null;
      if (v < lo) lo = v;
      if (v > hi) hi = v;
      return v;
    }),
  );
  const rows = z.length,
    cols = rows ? z[0].length : 0;
  const ext = Array.isArray(g.extent) && g.extent.length === 4 ? g.extent : [0, cols, 0, rows];
  const [x0, x1, y0, y1] = ext;
  const xs = Array.from({ length: cols }, (_, j) => x0 + ((j + 0.5) * (x1 - x0)) / cols);
  const ys = Array.from({ length: rows }, (_, i) => y0 + ((i + 0.5) * (y1 - y0)) / rows);
  return {
    episode: g.episode,
    shape: [rows, cols],
    extent: ext,
    height: g.height ?? null,
    z,
    xs,
    ys,
    min: lo,
    max: hi,
    initial_pos: Array.isArray(g.initial_pos) ? g.initial_pos : null,
    goal: Array.isArray(g.goal) ? g.goal : null,
    obstacle: Array.isArray(g.obstacle) && g.obstacle.length === 4 ? g.obstacle : null,
  };
}

function summarise(list) {
  list.sort((a, b) => a.episode - b.episode);
  let zmin = Infinity,
    zmax = -Infinity;
  for (const g of list) {
    if (g.min < zmin) zmin = g.min;
    if (g.max > zmax) zmax = g.max;
  }
  const finite = Number.isFinite(zmin);
  if (!finite) {
    zmin = 0;
    zmax = 1;
  }
  if (zmax <= zmin) zmax = zmin + 1e-9;
  return { runId: null, grids: list, zmin, zmax, finite, episodes: list.map((g) => g.episode) };
}

/** All grids of a run (cached). */
export function loadGrids(runId, { refresh = false } = {}) {
  if (!refresh && cache.has(runId)) return cache.get(runId);
  const p = api(`/api/runs/${runId}/grids`, { query: { full: 1 } }).then((data) => {
    const raw = Array.isArray(data) ? data : data?.grids || [];
    const set = summarise(raw.filter((g) => g?.values).map(normaliseGrid));
    set.runId = runId;
    return set;
  });
  p.catch(() => cache.delete(runId));
  cache.set(runId, p);
  return p;
}

/**
 * Bring a cached set up to date while a run trains: one request for the grids
 * after the last cached episode (`grids?full=1&since=E`).
 */
export async function updateGrids(runId) {
  const set = await (cache.get(runId) || loadGrids(runId));
  const since = set.episodes.length ? set.episodes[set.episodes.length - 1] + 1 : 0;
  const data = await api(`/api/runs/${runId}/grids`, { query: { full: 1, since } });
  const have = new Set(set.episodes);
  const recs = (Array.isArray(data) ? data : data?.grids || []).filter(
    (g) => g && !have.has(g.episode),
  );
  if (!recs.length) return { set, added: 0 };
  const merged = summarise([...set.grids, ...recs.filter((g) => g.values).map(normaliseGrid)]);
  merged.runId = runId;
  cache.set(runId, Promise.resolve(merged));
  return { set: merged, added: recs.length };
}

export function forgetGrids(runId) {
  cache.delete(runId);
}

/** Index of the last grid whose episode <= ep (0 when none). */
export function frameAtEpisode(set, ep) {
  const eps = set.episodes;
  let lo = 0,
    hi = eps.length - 1,
    ans = 0;
  while (lo <= hi) {
    const mid = (lo + hi) >> 1;
    if (eps[mid] <= ep) {
      ans = mid;
      lo = mid + 1;
    } else hi = mid - 1;
  }
  return ans;
}
