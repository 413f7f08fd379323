// The paper's Table II as a map: every grid cell is low/high uncertainty x
// low/high risk. Uncertainty: the latest grid's sigma, split at its median.
// Risk: collision rate of the training episodes whose chosen goal fell in the
// cell (episode rows' `goal` and `collisions`).

export const QUADRANTS = [
  {
    code: 0,
    key: "safe",
    label: "Safe area",
    long: "low uncertainty · low risk: safe area to work in",
    color: "#16a34a",
  },
  {
    code: 1,
    key: "low_reward",
    label: "Avoided: low reward",
    long: "low uncertainty · high risk: avoided due to low rewards",
    color: "#d97706",
  },
  {
    code: 2,
    key: "explore",
    label: "Active exploration",
    long: "high uncertainty · low risk: actively explored",
    color: "#2563eb",
  },
  {
    code: 3,
    key: "high_uncertainty",
    label: "Avoided: high uncertainty",
    long: "high uncertainty · high risk: avoided due to high uncertainties",
    color: "#dc2626",
  },
];

function median(values) {
  const v = values.filter((x) => x !== null && Number.isFinite(x)).sort((a, b) => a - b);
  if (!v.length) return null;
  const m = v.length >> 1;
  return v.length % 2 ? v[m] : (v[m - 1] + v[m]) / 2;
}

/**
 * grid: normalised grid ({z, extent, shape}); episodes: episode rows.
 * threshold: a visited cell is high risk when its collision rate > threshold
 * (0 = any collision). Unvisited cells count as low risk (`visited` false).
 * Returns {codes, visits, collided, rates, median, counts, visitedCells, episodesUsed}.
 */
/** Smallest block side (1, 2, 4, 8) giving ~`target` goals per block on average. */
export function autoBlock(shape, nEpisodes, target = 2) {
  const cells = shape[0] * shape[1];
  for (const b of [1, 2, 4, 8]) if (nEpisodes / Math.ceil(cells / (b * b)) >= target) return b;
  return Math.max(1, Math.min(8, Math.floor(Math.min(shape[0], shape[1]) / 2)));
}

export function computeRiskMap(grid, episodes, { threshold = 0, block = 1 } = {}) {
  const [rows, cols] = grid.shape;
  const [x0, x1, y0, y1] = grid.extent;
  const visits = Array.from({ length: rows }, () => new Array(cols).fill(0));
  const collided = Array.from({ length: rows }, () => new Array(cols).fill(0));
  let used = 0;
  for (const ep of episodes || []) {
    const g = ep?.goal;
    if (!Array.isArray(g) || g.length < 2 || !Number.isFinite(g[0]) || !Number.isFinite(g[1]))
      continue;
    const c = Math.floor(((g[0] - x0) / (x1 - x0)) * cols);
    const r = Math.floor(((g[1] - y0) / (y1 - y0)) * rows);
    if (r < 0 || c < 0 || r >= rows || c >= cols) {
      // goals on the far edge belong to the last cell
      if (r === rows || c === cols) {
        const rr = Math.min(r, rows - 1),
          cc = Math.min(c, cols - 1);
        if (rr >= 0 && cc >= 0) {
          visits[rr][cc]++;
          if ((ep.collisions || 0) > 0) collided[rr][cc]++;
          used++;
        }
      }
      continue;
    }
    visits[r][c]++;
    if ((ep.collisions || 0) > 0) collided[r][c]++;
    used++;
  }
  if (block > 1) {
    // risk is estimated over block x block squares of cells (sparse goals)
    for (let br = 0; br < rows; br += block) {
      for (let bc = 0; bc < cols; bc += block) {
        let n = 0,
          k = 0;
        for (let r = br; r < Math.min(rows, br + block); r++)
          for (let c = bc; c < Math.min(cols, bc + block); c++) {
            n += visits[r][c];
            k += collided[r][c];
          }
        for (let r = br; r < Math.min(rows, br + block); r++)
          for (let c = bc; c < Math.min(cols, bc + block); c++) {
            visits[r][c] = n;
            collided[r][c] = k;
          }
      }
    }
  }
  const med = median(grid.z.flat());
  const codes = [],
    rates = [];
  const counts = [0, 0, 0, 0];
  let visitedCells = 0;
  for (let r = 0; r < rows; r++) {
    const rowCodes = [],
      rowRates = [];
    for (let c = 0; c < cols; c++) {
      const s = grid.z[r][c];
      const n = visits[r][c];
      const rate = n ? collided[r][c] / n : null;
      if (n) visitedCells++;
      if (s === null || med === null) {
        rowCodes.push(null);
        rowRates.push(rate);
        continue;
      }
      const highU = s > med;
      const highR = rate !== null && rate > threshold;
      const code = (highU ? 2 : 0) + (highR ? 1 : 0);
      counts[code]++;
      rowCodes.push(code);
      rowRates.push(rate);
    }
    codes.push(rowCodes);
    rates.push(rowRates);
  }
  return {
    codes,
    visits,
    collided,
    rates,
    median: med,
    counts,
    visitedCells,
    episodesUsed: used,
    block,
  };
}
