// Curves and panels (Fig. 3b, Fig. 4 as 2x2 small multiples, Fig. 5b as two panels): the mean
// over seeds with its 95% bootstrap band, one line per setting (per dropout rate in Fig. 4).
import { esc, PALETTE, hexToRgba, PLOT_CONFIG, baseLayout, plotlyReady } from "../../util.js";

const METRIC = { test_success: "Test success", safe_success: "Safe success" };

export function renderCurves(el, fig) {
  const panels = fig.panels || [];
  if (el.dataset.panels !== String(panels.length)) {
    el.innerHTML = `<div class="study-panels study-panels-${panels.length > 1 ? "grid" : "one"}">${panels.map((p, i) => `<div class="study-panel" data-panel="${esc(p.task)}" data-index="${i}"></div>`).join("")}</div>`;
    el.dataset.panels = String(panels.length);
  }
  panels.forEach((p, i) => drawPanel(el.querySelector(`[data-index="${i}"]`), fig, p));
}

function drawPanel(div, fig, p) {
  const traces = [];
  p.lines.forEach((line, j) => {
    const color = PALETTE[j % PALETTE.length];
    if (!line.x.length) return;
    const lo = line.low.map((v, k) => (v === null ? line.mean[k] : v));
    const hi = line.high.map((v, k) => (v === null ? line.mean[k] : v));
    traces.push({ x: [...line.x, ...line.x.slice().reverse()], y: [...hi, ...lo.reverse()], fill: "toself", fillcolor: hexToRgba(color, 0.15), line: { width: 0 }, hoverinfo: "skip", showlegend: false, legendgroup: line.label, type: "scatter" });
    traces.push({ x: line.x, y: line.mean, name: `${line.label} (n=${line.seeds.length})`, line: { color, width: 2 }, legendgroup: line.label, type: "scatter", mode: "lines" });
  });
  const seeds = Math.max(0, ...p.lines.map((l) => l.seeds.length));
  const submitted = p.lines.reduce((a, l) => a + l.submitted, 0);
  const note = seeds ? `${seeds} seed(s)` : submitted ? "queued, no result yet" : "not run here";
  div.dataset.lines = String(p.lines.filter((l) => l.x.length).length);
  const layout = baseLayout({
    title: { text: `${esc(p.task)} · ${p.steps.toLocaleString("en")} steps · ${note}${p.smooth ? ` · moving average ${p.smooth} episodes` : ""}`, font: { size: 13 } },
    height: 320,
    margin: { l: 52, r: 12, t: 40, b: 40 },
    xaxis: { title: { text: "env steps" }, range: [0, p.steps], gridcolor: "#eef0f4" },
    yaxis: { title: { text: METRIC[fig.metric] || fig.metric }, range: [-0.02, 1.02], gridcolor: "#eef0f4" },
    legend: { orientation: "h", y: -0.25, font: { size: 11 } },
  });
  if (!plotlyReady()) { div.textContent = "Plotly did not load."; return; }
  window.Plotly.react(div, traces, layout, PLOT_CONFIG);
}
