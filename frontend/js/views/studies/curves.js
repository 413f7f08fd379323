// Curves and panels (Fig. 3b; Fig. 4 as 2x2 small multiples, one line per dropout rate;
// Fig. 5b as two panels): the mean over seeds with its 95% t-band per point, drawn within
// [0, 1] as in the report; the legend entry (label and n) is the report's (line.legend).
import { html, setHtml } from "../../html.js";
import { baseLayout, hexToRgba, PALETTE, PLOT_CONFIG, plotlyReady } from "../../util.js";
import { runsHtml } from "./runs.js";

const METRIC = { test_success: "Test success", safe_success: "Safe success" };

export function renderCurves(el, fig) {
  const panels = fig.panels || [];
  if (el.dataset.panels !== String(panels.length)) {
    const kind = panels.length > 1 ? "grid" : "one";
    const divs = panels.map(
      (p, i) => html`<div class="study-panel" data-panel="${p.task}" data-index="${i}"></div>`,
    );
    setHtml(
      el,
      html`<div class="study-panels study-panels-${kind}">${divs}</div>
        <div class="study-runs"></div>`,
    );
    el.dataset.panels = String(panels.length);
  }
  panels.forEach((p, i) => {
    drawPanel(el.querySelector(`[data-index="${i}"]`), fig, p);
  });
  setHtml(el.querySelector(".study-runs"), runsHtml(fig));
}

function lineTraces(line, color) {
  const lo = line.low.map((v, k) => (v === null ? line.mean[k] : Math.max(0, v)));
  const hi = line.high.map((v, k) => (v === null ? line.mean[k] : Math.min(1, v)));
  const band = {
    type: "scatter",
    x: [...line.x, ...line.x.slice().reverse()],
    y: [...hi, ...lo.reverse()],
    fill: "toself",
    fillcolor: hexToRgba(color, 0.15),
    line: { width: 0 },
    hoverinfo: "skip",
    showlegend: false,
    legendgroup: line.label,
  };
  const mean = {
    type: "scatter",
    mode: "lines",
    x: line.x,
    y: line.mean,
    name: line.legend,
    line: { color, width: 2 },
    legendgroup: line.label,
  };
  return [band, mean];
}

function panelTitle(p) {
  const seeds = Math.max(0, ...p.lines.map((l) => l.seeds.length));
  const submitted = p.lines.reduce((a, l) => a + l.submitted, 0);
  const note = seeds ? `${seeds} seed(s)` : submitted ? "queued, no result yet" : "not run here";
  const smooth = p.smooth ? ` · moving average ${p.smooth} episodes` : "";
  return `${p.task} · ${p.steps.toLocaleString("en")} steps · ${note}${smooth}`;
}

function drawPanel(div, fig, p) {
  const drawn = p.lines.filter((l) => l.x.length);
  const traces = p.lines.flatMap((l, j) =>
    l.x.length ? lineTraces(l, PALETTE[j % PALETTE.length]) : [],
  );
  div.dataset.lines = String(drawn.length);
  const layout = baseLayout({
    title: { text: panelTitle(p), font: { size: 13 } },
    height: 320,
    hovermode: "closest",
    margin: { l: 52, r: 12, t: 40, b: 40 },
    xaxis: { title: { text: "env steps" }, range: [0, p.steps], gridcolor: "#eef0f4" },
    yaxis: {
      title: { text: METRIC[fig.metric] || fig.metric },
      range: [-0.02, 1.02],
      gridcolor: "#eef0f4",
    },
    legend: { orientation: "h", y: -0.25, font: { size: 11 } },
  });
  if (!plotlyReady()) {
    div.textContent = "Plotly did not load.";
    return;
  }
  Plotly.react(div, traces, layout, PLOT_CONFIG);
}
