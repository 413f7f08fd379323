// The paper's Table II as a map: σ split at the median × collision rate per cell.
import { isObstacleTask } from "../../contract.js";
import { html, raw } from "../../html.js";
import { autoBlock, computeRiskMap, QUADRANTS } from "../../riskmap.js";
import { emptyState, fmtNum, fmtPct, PLOT_CONFIG, plotlyReady } from "../../util.js";
import { heatLayout, heatWidth, markerTraces } from "./heat-plot.js";

const LIGHT = ["#bbf7d0", "#fde68a", "#bfdbfe", "#fecaca"];
const THRESHOLDS = [
  ["0", "&gt; 0 (any collision)"],
  ["0.25", "&gt; 25%"],
  ["0.5", "&gt; 50%"],
];
const BLOCKS = [
  ["0", "auto blocks"],
  ["1", "single cells"],
  ["2", "2×2 cells"],
  ["4", "4×4 cells"],
  ["8", "8×8 cells"],
];

const optionsHtml = (list) => list.map(([v, l]) => html`<option value="${v}">${raw(l)}</option>`);

function notReadyHtml(run, set) {
  if (run.config?.critic === "nn") {
    return emptyState(
      "No risk map for the nn critic",
      "<p>The map splits cells by the critic's σ; the plain nn critic has none. Use a Bayesian critic.</p>",
    );
  }
  const noGrid = set && !set.grids.length ? " and recorded a grid" : "";
  return emptyState(
    "Not enough training yet",
    html`<p>The map needs an uncertainty grid and training episodes with their chosen goals: every cell is
      classified by the latest grid's σ (split at the median) and by the collision rate of the episodes
      whose goal fell in it. It appears once the run has trained${noGrid}.</p>`.text,
  );
}

function layoutHtml(g) {
  const obstacle = g.obstacle ? html`<span><i class="sq"></i>obstacle</span>` : "";
  return html`<div class="risk-layout">
    <div class="card heat-panel"><div class="heat-box" style="width:${heatWidth(g, { colorbar: false })}px">
      <div class="heat-plot" id="risk-plot" role="img" aria-label="Uncertainty and risk map"></div></div>
      <div class="heat-legend small"><span><i class="dot dot-init"></i>initial gripper</span>${obstacle}
        <span><i class="sq light"></i>lighter: no episode chose a goal here</span></div></div>
    <div class="card card-pad">
      <h3>Table II as a map</h3>
      <div class="legend-quads" id="risk-legend"></div>
      <p class="small muted" style="margin-top:10px">Uncertainty: σ of the latest grid
        (episode <span id="risk-ep"></span>)
        above / below its median. Risk: share of training episodes whose chosen goal fell in the cell and that
        touched the obstacle.</p>
      <label class="small">High risk when the collision rate is
        <select id="risk-threshold">${optionsHtml(THRESHOLDS)}</select></label>
      <label class="small" style="display:block;margin-top:6px">Risk estimated over
        <select id="risk-block">${optionsHtml(BLOCKS)}</select></label>
      <p class="small muted" id="risk-summary"></p>
    </div></div>`;
}

function legendHtml(counts) {
  const total = counts.reduce((a, b) => a + b, 0) || 1;
  const q = (
    i,
  ) => html`<div class="q" style="background:${QUADRANTS[i].color}">${QUADRANTS[i].label}
    <small>${fmtPct(counts[i] / total)} of cells</small></div>`;
  return html`<div></div><div class="hdr">Low risk</div><div class="hdr">High risk</div>
    <div class="hdr">Low uncertainty</div>${q(0)}${q(1)}
    <div class="hdr">High uncertainty</div>${q(2)}${q(3)}`;
}

function cellText(rm, g, r, k) {
  const c = rm.codes[r][k];
  const n = rm.visits[r][k];
  const q = c === null ? "no σ" : QUADRANTS[c].label;
  const goals = n
    ? `${n} episode${n === 1 ? "" : "s"} with a goal here, ${rm.collided[r][k]} collided (${fmtPct(rm.rates[r][k])})`
    : "no episode chose a goal here";
  return `${q}<br>σ ${fmtNum(g.z[r][k])} (median ${fmtNum(rm.median)})<br>${goals}`;
}

function riskTrace(rm, g) {
  // codes 0-3 (visited cells) in the quadrant colours, 4-7 (unvisited) lighter
  const z = rm.codes.map((row, r) =>
    row.map((c, k) => (c === null ? null : rm.visits[r][k] ? c : c + 4)),
  );
  const colorscale = [];
  [...QUADRANTS.map((q) => q.color), ...LIGHT].forEach((col, i) => {
    colorscale.push([i / 8, col], [(i + 1) / 8, col]);
  });
  const text = rm.codes.map((row, r) => row.map((_, k) => cellText(rm, g, r, k)));
  return {
    type: "heatmap",
    x: g.xs,
    y: g.ys,
    z,
    zmin: 0,
    zmax: 8,
    colorscale,
    showscale: false,
    text,
    hovertemplate: "%{text}<extra></extra>",
    xgap: 0.5,
    ygap: 0.5,
  };
}

/** The risk map section; threshold and block size live in the store. */
export function mountRisk($, store) {
  const body = $("#risk-body");
  let plot = null;
  function draw() {
    const { grids: set, episodes, run, riskThreshold, riskBlock } = store.get();
    const eps = [...episodes.values()];
    if (!set?.grids.length || !eps.length) {
      if (plot && plotlyReady()) Plotly.purge(plot);
      plot = null;
      body.innerHTML = notReadyHtml(run, set);
      return;
    }
    const g = set.grids[set.grids.length - 1];
    const block = riskBlock || autoBlock(g.shape, eps.length);
    const rm = computeRiskMap(g, eps, { threshold: riskThreshold, block });
    if (!plot) {
      body.innerHTML = layoutHtml(g).text;
      plot = $("#risk-plot");
      $("#risk-threshold").value = String(riskThreshold);
      $("#risk-threshold").addEventListener("change", (e) =>
        store.set({ riskThreshold: Number(e.target.value) }),
      );
      $("#risk-block").addEventListener("change", (e) =>
        store.set({ riskBlock: Number(e.target.value) }),
      );
    }
    $("#risk-legend").innerHTML = legendHtml(rm.counts).text;
    $("#risk-ep").textContent = String(g.episode);
    const noObstacle = isObstacleTask(run.config?.task)
      ? ""
      : " This task has no obstacle, so no cell is risky.";
    $("#risk-summary").textContent =
      `${rm.episodesUsed} episodes placed on the grid; risk estimated over ${rm.block}×${rm.block}-cell blocks; ` +
      `${rm.visitedCells} of ${g.shape[0] * g.shape[1]} cells lie in a block some episode chose. ` +
      `Cells in blocks no episode chose are drawn lighter and count as low risk.${noObstacle}`;
    const lay = heatLayout(g, `Latest grid · episode ${g.episode}`);
    Plotly.react(plot, [riskTrace(rm, g), ...markerTraces(g).slice(0, 1)], lay, PLOT_CONFIG);
  }
  store.subscribe(["riskThreshold", "riskBlock"], draw);
  return { draw };
}
