// Plotly pieces of an uncertainty heatmap (paper Fig. 3a / 5a): traces, layout,
// the obstacle rectangle and the two markers drawn as HTML dots over the plot.
import { html } from "../../html.js";
import { fmtNum } from "../../util.js";

const HEAT_COLORSCALE = "Viridis";
const AXIS = { zeroline: false, showgrid: false, constrain: "domain" };
const whiteRing = () => ({ color: "#fff", width: 2 });

export const MARKER_LEGEND = html`<div class="heat-legend small">
  <span><i class="dot dot-init"></i>initial gripper</span><span><i class="dot dot-goal"></i>chosen goal</span>
  <span class="obst-key"><i class="sq"></i>obstacle</span></div>`;

/** Plotly traces of the two markers (used by the risk map, where they do not move). */
export function markerTraces(g) {
  const ip = g.initial_pos;
  const goal = g.goal;
  const hover = (what) => `${what}<br>(%{x:.3f}, %{y:.3f})<extra></extra>`;
  return [
    {
      type: "scatter",
      mode: "markers",
      x: ip ? [ip[0]] : [],
      y: ip ? [ip[1]] : [],
      name: "initial gripper",
      marker: { color: "#2563eb", size: 13, line: whiteRing() },
      hovertemplate: hover("initial gripper"),
    },
    {
      type: "scatter",
      mode: "markers",
      x: goal ? [goal[0]] : [],
      y: goal ? [goal[1]] : [],
      name: "chosen goal",
      marker: { color: "#ef4444", size: 13, symbol: "circle", line: whiteRing() },
      hovertemplate: hover("chosen goal"),
    },
  ];
}

function putMarker(m, p, label, xa, ya) {
  if (!m) return;
  if (!p) {
    m.hidden = true;
    m.removeAttribute("data-x");
    m.removeAttribute("data-y");
    return;
  }
  const px = xa._offset + xa.l2p(p[0]);
  const py = ya._offset + ya.l2p(p[1]);
  const inX = px >= xa._offset - 1 && px <= xa._offset + xa._length + 1;
  const inY = py >= ya._offset - 1 && py <= ya._offset + ya._length + 1;
  m.hidden = !(inX && inY);
  m.style.transform = `translate(${px.toFixed(1)}px, ${py.toFixed(1)}px)`;
  m.dataset.x = String(p[0]);
  m.dataset.y = String(p[1]);
  m.title = `${label} (${fmtNum(p[0])}, ${fmtNum(p[1])})`;
}

// Slider frames move the two markers as HTML dots over the plot (no Plotly call),
// so a frame costs one Plotly.restyle of z.
export function placeMarkers(div, g) {
  const box = div.parentElement;
  const fl = div._fullLayout;
  if (!box || !fl?.xaxis || !fl.yaxis) return;
  putMarker(box.querySelector(".m-init"), g.initial_pos, "initial gripper", fl.xaxis, fl.yaxis);
  putMarker(box.querySelector(".m-goal"), g.goal, "chosen goal", fl.xaxis, fl.yaxis);
}

export function attachMarkers(div, getGrid) {
  const redo = () => {
    const g = getGrid();
    if (g) placeMarkers(div, g);
  };
  div.on("plotly_afterplot", redo);
  div.on("plotly_relayout", redo);
  redo();
}

export function obstacleShapes(g) {
  const o = g.obstacle;
  if (!o) return [];
  const line = { color: "#111827", width: 2 };
  return [
    {
      type: "rect",
      xref: "x",
      yref: "y",
      x0: o[0],
      x1: o[1],
      y0: o[2],
      y1: o[3],
      line,
      fillcolor: "rgba(17,24,39,0.55)",
    },
  ];
}

/** Width that fits the plot area to the grid's aspect ratio (equal metres on both axes). */
export function heatWidth(g, { colorbar = true, height = 430 } = {}) {
  const [x0, x1, y0, y1] = g.extent;
  const aspect = Math.abs((x1 - x0) / (y1 - y0)) || 1;
  const w = (height - 74) * aspect + 64 + (colorbar ? 96 : 0);
  return Math.round(Math.max(320, Math.min(640, w)));
}

export function heatLayout(g, title) {
  const [x0, x1, y0, y1] = g.extent;
  const axisTitle = (text) => ({ text, font: { size: 11 } });
  return {
    margin: { l: 54, r: 10, t: 30, b: 44 },
    paper_bgcolor: "rgba(0,0,0,0)",
    plot_bgcolor: "#fff",
    font: { family: "Inter, system-ui, sans-serif", size: 12, color: "#1f2937" },
    title: { text: title, font: { size: 13 }, x: 0.02, xanchor: "left" },
    xaxis: { ...AXIS, title: axisTitle("x (m)"), range: [x0, x1] },
    yaxis: { ...AXIS, title: axisTitle("y (m)"), range: [y0, y1], scaleanchor: "x", scaleratio: 1 },
    shapes: obstacleShapes(g),
    showlegend: false,
    hovermode: "closest",
  };
}

export function heatTraces(set, g) {
  return [
    {
      type: "heatmap",
      x: g.xs,
      y: g.ys,
      z: g.z,
      zmin: set.zmin,
      zmax: set.zmax,
      zauto: false,
      colorscale: HEAT_COLORSCALE,
      colorbar: { title: { text: "σ of Q", side: "right" }, thickness: 12, len: 0.9 },
      hovertemplate: "x %{x:.3f}, y %{y:.3f}<br>σ %{z:.4g}<extra></extra>",
      showscale: true,
      name: "σ",
    },
  ];
}

/** Plot title: run id, critic and (dropout critics) its rate. */
export function panelTitle(run, set) {
  const c = run?.config || {};
  const rate =
    c.critic === "mc_dropout" || c.critic === "concrete_dropout" ? ` p=${c.dropout}` : "";
  return `#${set.runId} ${c.critic ?? ""}${rate}`;
}

/** One heatmap frame: z (colour range fixed), the obstacle when it moved, the markers. */
export function restyleFrame(div, g) {
  Plotly.restyle(div, { z: [g.z] }, [0]);
  const obs = JSON.stringify(g.obstacle);
  if (div.dataset.obstacle !== undefined && div.dataset.obstacle !== obs) {
    Plotly.relayout(div, { shapes: obstacleShapes(g) });
  }
  div.dataset.obstacle = obs;
  placeMarkers(div, g);
}
