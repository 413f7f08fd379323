// Learning curves of one run (success, return, losses, Q, σ, collisions, learned dropout rates).
import { html } from "../../html.js";
import {
  baseLayout,
  emptyState,
  errorBox,
  movingAverage,
  PLOT_CONFIG,
  plotlyReady,
} from "../../util.js";

const DROPOUT_COLORS = [
  "#7c3aed",
  "#db2777",
  "#0891b2",
  "#65a30d",
  "#ea580c",
  "#475569",
  "#2563eb",
  "#dc2626",
];
const GRID = "#eef0f4";
const NO_VALUES = "no values yet: recorded once the first gradient updates ran";
// fresh objects per trace: Plotly writes into the layouts and traces it is given
const markers = () => ({ mode: "lines+markers", marker: { size: 5 } });
const twoAxes = () => ({ l: 50, r: 44, t: 8, b: 34 });

const axisTitle = (text) => ({ text, font: { size: 10 } });

function line(x, y, name, color, extra = {}) {
  const mode = x.length < 3 ? "lines+markers" : "lines";
  return { type: "scatter", mode, x, y, name, line: { color, width: 2 }, ...extra };
}

function layout(extra) {
  return baseLayout({
    margin: { l: 50, r: 14, t: 8, b: 34 },
    legend: { orientation: "h", y: -0.24, x: 0, font: { size: 11 } },
    xaxis: { title: { text: "env steps", font: { size: 11 } }, gridcolor: GRID, zeroline: false },
    uirevision: "keep",
    ...extra,
  });
}

const finite = (t) => (t.y || []).some((v) => v !== null && v !== undefined && Number.isFinite(v));

function react(div, traces, lay, emptyText = NO_VALUES) {
  const font = { color: "#6b7280", size: 12 };
  const note = {
    text: emptyText,
    xref: "paper",
    yref: "paper",
    x: 0.5,
    y: 0.5,
    showarrow: false,
    font,
  };
  lay.annotations = traces.some(finite) ? [] : [note];
  Plotly.react(div, traces, lay, PLOT_CONFIG);
}

/** The card markup of every panel; `obstacle` only changes the collisions title. */
export function curvesHtml(obstacle) {
  const card = (title, id, extra = "") =>
    html`<div class="card plot-card"${extra}><h3>${title}</h3>
      <div class="plot" id="${id}" style="height:280px"></div></div>`;
  const noObstacle = html` <span class="muted small">(no obstacle on this task)</span>`;
  return html`${card("Success", "p-success")}${card("Return", "p-return")}
    ${card("Critic / actor loss", "p-loss")}${card("Mean Q", "p-q")}${card("Uncertainty σ", "p-sigma")}
    ${card(html`Collisions${obstacle ? "" : noObstacle}`, "p-coll")}
    ${card("Learned dropout rates", "p-dropout", html` id="card-dropout" hidden`)}`;
}

function emptyCurves(status) {
  if (status === "queued") {
    return emptyState(
      "Waiting for a worker",
      html`<p>This run is queued. It starts when a worker is free (<code>ugarl serve --workers N</code>
        or <code>ugarl worker</code>); this page updates live.</p>`.text,
    );
  }
  if (status === "running") {
    return emptyState(
      "No metrics yet",
      "<p>The first episode is in progress; curves appear here as episodes finish.</p>",
    );
  }
  const hint = status === "failed" ? "See the error above, fix the config and retry." : "";
  return emptyState("No metrics yet", html`<p>This run recorded no metrics. ${hint}</p>`.text);
}

function drawSuccess($, eps, evs, win, obstacle) {
  const ex = eps.map((r) => r.env_steps);
  const evx = evs.map((r) => r.env_steps);
  const succ = [
    line(
      ex,
      movingAverage(
        eps.map((r) => r.success),
        win,
      ),
      `train success (MA ${win})`,
      "#94a3b8",
    ),
    line(
      evx,
      evs.map((r) => r.test_success),
      "test success",
      "#2563eb",
      markers(),
    ),
  ];
  if (obstacle) {
    const dash = { line: { color: "#059669", width: 2, dash: "dash" } };
    succ.push(
      line(
        evx,
        evs.map((r) => r.safe_success),
        "safe success",
        "#059669",
        { ...markers(), ...dash },
      ),
    );
  }
  react(
    $("#p-success"),
    succ,
    layout({ yaxis: { range: [-0.03, 1.03], tickformat: ".0%", gridcolor: GRID } }),
  );
  const ret = [
    line(
      ex,
      movingAverage(
        eps.map((r) => r.return),
        win,
      ),
      `train return (MA ${win})`,
      "#94a3b8",
    ),
    line(
      evx,
      evs.map((r) => r.test_return),
      "test return",
      "#7c3aed",
      markers(),
    ),
  ];
  react($("#p-return"), ret, layout());
}

function drawLearning($, eps, critic) {
  const ex = eps.map((r) => r.env_steps);
  const loss = [
    line(
      ex,
      eps.map((r) => r.critic_loss),
      "critic loss",
      "#dc2626",
    ),
    line(
      ex,
      eps.map((r) => r.actor_loss),
      "actor loss",
      "#d97706",
      { yaxis: "y2" },
    ),
  ];
  const y2 = { overlaying: "y", side: "right", title: axisTitle("actor"), showgrid: false };
  const lossAxes = {
    yaxis: { title: axisTitle("critic"), gridcolor: GRID },
    yaxis2: y2,
    margin: twoAxes(),
  };
  react($("#p-loss"), loss, layout(lossAxes));
  react(
    $("#p-q"),
    [
      line(
        ex,
        eps.map((r) => r.q_mean),
        "mean Q (batch)",
        "#0891b2",
      ),
    ],
    layout(),
  );
  const dotted = { line: { color: "#64748b", width: 1.5, dash: "dot" } };
  const sigma = [
    line(
      ex,
      eps.map((r) => r.sigma_mean),
      "σ of Q (training batch)",
      "#7c3aed",
    ),
    line(
      ex,
      eps.map((r) => r.score_chosen),
      "σ of the chosen goal",
      "#dc2626",
      { mode: "markers", marker: { size: 3 } },
    ),
    line(
      ex,
      eps.map((r) => r.score_mean),
      "mean σ of the candidates",
      "#64748b",
      dotted,
    ),
  ];
  react(
    $("#p-sigma"),
    sigma,
    layout(),
    critic === "nn" ? "the nn critic has no predictive σ" : undefined,
  );
}

function drawCollisions($, eps, win) {
  const ex = eps.map((r) => r.env_steps);
  const collided = eps.map((r) => ((r.collisions || 0) > 0 ? 1 : 0));
  const traces = [
    {
      type: "bar",
      x: ex,
      y: eps.map((r) => r.collisions ?? 0),
      name: "collision steps",
      marker: { color: "rgba(220,38,38,0.45)" },
    },
    line(ex, movingAverage(collided, win), `episodes with a collision (MA ${win})`, "#7f1d1d", {
      yaxis: "y2",
    }),
  ];
  const yaxis = { title: axisTitle("steps in contact"), gridcolor: GRID, rangemode: "tozero" };
  const yaxis2 = {
    overlaying: "y",
    side: "right",
    range: [0, 1],
    tickformat: ".0%",
    showgrid: false,
  };
  react($("#p-coll"), traces, layout({ bargap: 0, yaxis, yaxis2, margin: twoAxes() }));
}

function drawDropout($, eps, critic) {
  const withRates = eps.filter((r) => Array.isArray(r.dropout_rates) && r.dropout_rates.length);
  const first = JSON.stringify(withRates[0]?.dropout_rates);
  // learned rates: concrete dropout (fixed-rate critics may report their constant p too)
  const varies =
    withRates.length > 1 && withRates.some((r) => JSON.stringify(r.dropout_rates) !== first);
  const card = $("#card-dropout");
  if (!withRates.length || !(critic === "concrete_dropout" || varies)) {
    card.hidden = true;
    return;
  }
  card.hidden = false;
  const layers = Math.max(...withRates.map((r) => r.dropout_rates.length));
  const x = withRates.map((r) => r.env_steps);
  const traces = [];
  for (let i = 0; i < layers; i++) {
    const y = withRates.map((r) => r.dropout_rates[i] ?? null);
    traces.push(line(x, y, `layer ${i + 1}`, DROPOUT_COLORS[i % DROPOUT_COLORS.length]));
  }
  react(
    $("#p-dropout"),
    traces,
    layout({ yaxis: { title: axisTitle("p"), gridcolor: GRID, rangemode: "tozero" } }),
  );
}

/** Redraw every curve from the store's episodes and evaluations. */
export function drawCurves($, { run, episodes, evals }, obstacle) {
  if (!plotlyReady()) {
    $("#curves-empty").innerHTML = errorBox("Plotly did not load (/static/plotly.min.js).");
    return;
  }
  const eps = [...episodes.values()].sort((a, b) => a.episode - b.episode);
  const evs = [...evals.values()].sort((a, b) => a.epoch - b.epoch);
  const curves = $("#curves");
  if (!eps.length && !evs.length) {
    curves.hidden = true;
    $("#curves-empty").innerHTML = emptyCurves(run.status);
    return;
  }
  curves.hidden = false;
  $("#curves-empty").innerHTML = "";
  const win = Math.max(1, Math.min(50, Math.ceil(eps.length / 5)));
  const plural = win === 1 ? "" : "s";
  $("#curves-note").textContent =
    `${eps.length} episodes · ${evs.length} evaluation epochs · ` +
    `train curves are moving averages over ${win} episode${plural}`;
  const critic = run.config?.critic;
  drawSuccess($, eps, evs, win, obstacle);
  drawLearning($, eps, critic);
  drawCollisions($, eps, win);
  drawDropout($, eps, critic);
}
