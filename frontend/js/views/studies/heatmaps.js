// Heatmaps (Fig. 3a, Fig. 5a): sigma of Q over goals, one row per critic, one column per
// episode, with the chosen goal (x), the gripper's start (o) and the obstacle (rectangle).
import { esc, PLOT_CONFIG, plotlyReady } from "../../util.js";

function linspace(a, b, n) {
  return Array.from({ length: n }, (_, k) => (n === 1 ? a : a + ((b - a) * k) / (n - 1)));
}

function episodeTitle(ep, steps) {
  return ep < 0 ? `after ${steps.toLocaleString("en")} steps` : `episode ${ep + 1}`;
}

export function renderHeatmaps(el, fig) {
  const steps = fig.budgets[0].steps;
  el.innerHTML = `<div class="heat-grid" style="grid-template-columns: 120px repeat(${fig.episodes.length}, minmax(0, 1fr))">
    <div></div>${fig.episodes.map((ep) => `<div class="heat-col-head">${esc(episodeTitle(ep, steps))}</div>`).join("")}
    ${fig.rows.map((row, i) => `<div class="heat-row-head">${esc(row.label)}${row.seed !== null ? `<br><span class="muted">seed ${row.seed} · <a href="#/runs/${row.run_id}">run #${row.run_id}</a></span>` : ""}</div>
      ${fig.episodes.map((ep, j) => `<div class="heat-cell" data-row="${i}" data-col="${j}"></div>`).join("")}`).join("")}
  </div>`;
  fig.rows.forEach((row, i) => {
    const cells = new Map(row.cells.map((c) => [c.episode, c]));
    fig.episodes.forEach((ep, j) => {
      const div = el.querySelector(`.heat-cell[data-row="${i}"][data-col="${j}"]`);
      const c = cells.get(ep);
      if (!c || !c.values) { div.innerHTML = `<p class="muted heat-empty">no grid yet</p>`; return; }
      div.dataset.drawn = "1";
      drawCell(div, c);
    });
  });
}

function drawCell(div, c) {
  const [x0, x1, y0, y1] = c.extent;
  const [ny, nx] = c.shape;
  const traces = [{ type: "heatmap", x: linspace(x0, x1, nx), y: linspace(y0, y1, ny), z: c.values, colorscale: "Viridis", showscale: false, hovertemplate: "x %{x:.3f}<br>y %{y:.3f}<br>σ %{z:.4f}<extra></extra>" }];
  if (c.goal) traces.push({ type: "scatter", mode: "markers", x: [c.goal[0]], y: [c.goal[1]], marker: { symbol: "x", size: 11, color: "#ef4444", line: { width: 1, color: "#fff" } }, name: "chosen goal", hovertemplate: `chosen goal<br>σ percentile ${c.goal_percentile === null ? "–" : (100 * c.goal_percentile).toFixed(0)}%<extra></extra>` });
  if (c.initial_pos) traces.push({ type: "scatter", mode: "markers", x: [c.initial_pos[0]], y: [c.initial_pos[1]], marker: { symbol: "circle-open", size: 9, color: "#fff" }, name: "gripper start", hoverinfo: "name" });
  const shapes = c.obstacle ? [{ type: "rect", x0: c.obstacle[0], x1: c.obstacle[1], y0: c.obstacle[2], y1: c.obstacle[3], line: { color: "#f97316", width: 2 } }] : [];
  const layout = { height: 210, margin: { l: 30, r: 6, t: 6, b: 24 }, showlegend: false, shapes, xaxis: { range: [x0, x1], constrain: "domain", tickfont: { size: 9 } }, yaxis: { range: [y0, y1], scaleanchor: "x", constrain: "domain", tickfont: { size: 9 } }, paper_bgcolor: "rgba(0,0,0,0)" };
  if (!plotlyReady()) { div.textContent = "Plotly did not load."; return; }
  window.Plotly.react(div, traces, layout, { ...PLOT_CONFIG, displayModeBar: false });
}
