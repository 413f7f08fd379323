// Heatmaps (Fig. 3a, Fig. 5a): sigma of Q over goals, one row per critic, one column per
// episode, with the chosen goal (x), the gripper's start (o) and the obstacle (rectangle).
import { html, setHtml, when } from "../../html.js";
import { PLOT_CONFIG, plotlyReady } from "../../util.js";

function linspace(a, b, n) {
  return Array.from({ length: n }, (_, k) => (n === 1 ? a : a + ((b - a) * k) / (n - 1)));
}

function episodeTitle(ep, steps) {
  return ep < 0 ? `after ${steps.toLocaleString("en")} steps` : `episode ${ep + 1}`;
}

function rowHtml(row, i, episodes) {
  const seed = when(
    row.seed !== null,
    () => html`<br><span class="muted">seed ${row.seed} · <a href="#/runs/${row.run_id}">run
      #${row.run_id}</a></span>`,
  );
  const cells = episodes.map(
    (_, j) => html`<div class="heat-cell" data-row="${i}" data-col="${j}"></div>`,
  );
  return html`<div class="heat-row-head">${row.label}${seed}</div>${cells}`;
}

export function renderHeatmaps(el, fig) {
  const steps = fig.budgets[0].steps;
  const heads = fig.episodes.map(
    (ep) => html`<div class="heat-col-head">${episodeTitle(ep, steps)}</div>`,
  );
  setHtml(
    el,
    html`<div class="heat-grid" data-columns="${fig.episodes.length}">
      <div></div>${heads}${fig.rows.map((row, i) => rowHtml(row, i, fig.episodes))}</div>`,
  );
  el.firstElementChild.style.gridTemplateColumns = `120px repeat(${fig.episodes.length}, minmax(0, 1fr))`;
  fig.rows.forEach((row, i) => {
    const cells = new Map(row.cells.map((c) => [c.episode, c]));
    fig.episodes.forEach((ep, j) => {
      const div = el.querySelector(`.heat-cell[data-row="${i}"][data-col="${j}"]`);
      const c = cells.get(ep);
      if (!c?.values) {
        div.innerHTML = `<p class="muted heat-empty">no grid yet</p>`;
        return;
      }
      div.dataset.drawn = "1";
      drawCell(div, c);
    });
  });
}

function markerTraces(c) {
  const out = [];
  if (c.goal) {
    const pct = c.goal_percentile === null ? "–" : `${(100 * c.goal_percentile).toFixed(0)}%`;
    out.push({
      type: "scatter",
      mode: "markers",
      x: [c.goal[0]],
      y: [c.goal[1]],
      marker: { symbol: "x", size: 11, color: "#ef4444", line: { width: 1, color: "#fff" } },
      hovertemplate: `chosen goal<br>σ percentile ${pct}<extra></extra>`,
    });
  }
  if (c.initial_pos) {
    out.push({
      type: "scatter",
      mode: "markers",
      x: [c.initial_pos[0]],
      y: [c.initial_pos[1]],
      marker: { symbol: "circle-open", size: 9, color: "#fff" },
      name: "gripper start",
      hoverinfo: "name",
    });
  }
  return out;
}

function drawCell(div, c) {
  const [x0, x1, y0, y1] = c.extent;
  const [ny, nx] = c.shape;
  const heat = {
    type: "heatmap",
    x: linspace(x0, x1, nx),
    y: linspace(y0, y1, ny),
    z: c.values,
    colorscale: "Viridis",
    showscale: false,
    hovertemplate: "x %{x:.3f}<br>y %{y:.3f}<br>σ %{z:.4f}<extra></extra>",
  };
  const [ox0, ox1, oy0, oy1] = c.obstacle || [];
  const line = { color: "#f97316", width: 2 };
  const shapes = c.obstacle ? [{ type: "rect", x0: ox0, x1: ox1, y0: oy0, y1: oy1, line }] : [];
  const axis = { constrain: "domain", tickfont: { size: 9 } };
  const layout = {
    height: 210,
    margin: { l: 30, r: 6, t: 6, b: 24 },
    showlegend: false,
    shapes,
    xaxis: { ...axis, range: [x0, x1] },
    yaxis: { ...axis, range: [y0, y1], scaleanchor: "x" },
    paper_bgcolor: "rgba(0,0,0,0)",
  };
  if (!plotlyReady()) {
    div.textContent = "Plotly did not load.";
    return;
  }
  Plotly.react(div, [heat, ...markerTraces(c)], layout, { ...PLOT_CONFIG, displayModeBar: false });
}
