// Plotly traces and layout of the compare view: per group a mean line, a std or CI
// band and faint per-seed lines; one panel (x/y axis pair) per task.
import { isObstacleTask } from "../../contract.js";
import { esc, hexToRgba, PALETTE } from "../../util.js";

export const METRICS = [
  { value: "test_success", label: "Test success", rate: true },
  { value: "safe_success", label: "Safe success (obstacle tasks)", rate: true },
  { value: "test_return", label: "Test return" },
  { value: "success", label: "Train success (episodes)", rate: true },
  { value: "return", label: "Train return" },
  { value: "critic_loss", label: "Critic loss" },
  { value: "actor_loss", label: "Actor loss" },
  { value: "q_mean", label: "Mean Q" },
  { value: "sigma_mean", label: "Mean σ" },
  { value: "collisions", label: "Collisions per episode" },
];
export const RATE = new Set(METRICS.filter((m) => m.rate).map((m) => m.value));

export const taskOf = (g) => g.task ?? g.key?.task ?? "all";

/** Groups that differ only by task share a colour. */
export function colorKey(g) {
  const k = { ...(g.key || {}) };
  delete k.task;
  return JSON.stringify(k);
}

export function groupColors(groups) {
  const colors = new Map();
  for (const g of groups) {
    const k = colorKey(g);
    if (!colors.has(k)) colors.set(k, PALETTE[colors.size % PALETTE.length]);
  }
  return colors;
}

function bandOf(g, band) {
  if (band === "ci" && g.ci_low && g.ci_high) return [g.ci_low, g.ci_high];
  if (!g.std) return [null, null];
  const off = (sign) =>
    g.mean.map((m, i) => (m === null || g.std[i] === null ? null : m + sign * g.std[i]));
  return [off(-1), off(1)];
}

/** Every trace of the plot for `groups` (+ `safeGroups` dashed). */
export function buildTraces(groups, safeGroups, { seeds, band }) {
  let points = 0;
  for (const g of groups) points += g.env_steps.length * (1 + (seeds ? (g.seeds || []).length : 0));
  const type = points > 60000 ? "scattergl" : "scatter";
  const colors = groupColors(groups);
  const tasks = [...new Set(groups.map(taskOf))];
  const traces = [];
  const legendSeen = new Set();
  const addGroup = (g, ti, safe) => {
    const color = colors.get(colorKey(g)) || PALETTE[0];
    const axes = { xaxis: ti === 0 ? "x" : `x${ti + 1}`, yaxis: ti === 0 ? "y" : `y${ti + 1}` };
    const x = g.env_steps;
    const label = g.label || JSON.stringify(g.key);
    const common = { type, mode: "lines", ...axes, legendgroup: colorKey(g) };
    const quiet = { ...common, hoverinfo: "skip", showlegend: false };
    const name = safe ? `${label} · safe` : label;
    if (seeds && !safe) {
      for (const s of g.seeds || []) {
        const line = { color: hexToRgba(color, 0.28), width: 1 };
        const seedName = `run ${s.run} (seed ${s.seed})`;
        traces.push({
          ...quiet,
          x: s.env_steps,
          y: s.values,
          line,
          name: seedName,
          meta: { kind: "seed", run: s.run },
        });
      }
    }
    const [lo, hi] = band === "none" ? [null, null] : bandOf(g, band);
    if (lo && hi) {
      const edge = { width: 0, color };
      traces.push({
        ...quiet,
        x,
        y: lo,
        line: edge,
        name: `${name} band low`,
        meta: { kind: "band-low" },
      });
      const fill = { fill: "tonexty", fillcolor: hexToRgba(color, safe ? 0.1 : 0.18) };
      traces.push({
        ...quiet,
        x,
        y: hi,
        line: { ...edge },
        ...fill,
        name: `${name} band`,
        meta: { kind: "band", band },
      });
    }
    traces.push({
      ...common,
      x,
      y: g.mean,
      name,
      showlegend: !legendSeen.has(name),
      line: { color, width: 2.4, dash: safe ? "dash" : "solid" },
      customdata: g.n,
      hovertemplate: `%{y:.3f} (n=%{customdata})<extra>${esc(name)}</extra>`,
      meta: { kind: "mean", group: label, safe },
    });
    legendSeen.add(name);
  };
  tasks.forEach((t, ti) => {
    for (const g of groups.filter((gg) => taskOf(gg) === t)) addGroup(g, ti, false);
    for (const g of safeGroups.filter((gg) => taskOf(gg) === t)) addGroup(g, ti, true);
  });
  return { traces, tasks, colors, points };
}

/** One x/y axis pair per task side by side; rates on a 0-100% axis. */
export function buildLayout(tasks, { metric, smooth, safeShown, revision }) {
  const metricLabel = METRICS.find((m) => m.value === metric)?.label || metric;
  const gap = 0.06;
  const w = (1 - gap * (tasks.length - 1)) / tasks.length;
  const dashedNote = " <span style='color:#6b7280'>(dashed: safe success)</span>";
  const title = (t, i) => ({
    text: `<b>${esc(t)}</b>${isObstacleTask(t) && safeShown ? dashedNote : ""}`,
    x: i * (w + gap) + w / 2,
    y: 1.0,
    xref: "paper",
    yref: "paper",
    yanchor: "bottom",
    showarrow: false,
    font: { size: 13 },
  });
  const layout = {
    margin: { l: 56, r: 16, t: 36, b: 40 },
    paper_bgcolor: "rgba(0,0,0,0)",
    plot_bgcolor: "#fff",
    font: { family: "Inter, system-ui, sans-serif", size: 12, color: "#1f2937" },
    hovermode: "x unified",
    legend: { orientation: "h", x: 0, y: -0.16, font: { size: 12 } },
    annotations: tasks.map(title),
    uirevision: revision,
  };
  const rate = () => (RATE.has(metric) ? { range: [-0.02, 1.02], tickformat: ".0%" } : {});
  const yTitle = { title: { text: metricLabel + (smooth ? " (MA 50)" : ""), font: { size: 11 } } };
  tasks.forEach((_, i) => {
    const sfx = i === 0 ? "" : String(i + 1);
    const domain = [i * (w + gap), i * (w + gap) + w];
    const xTitle = { text: "env steps", font: { size: 11 } };
    layout[`xaxis${sfx}`] = {
      domain,
      anchor: `y${sfx}`,
      title: xTitle,
      gridcolor: "#eef0f4",
      zeroline: false,
    };
    layout[`yaxis${sfx}`] = {
      anchor: `x${sfx}`,
      gridcolor: "#eef0f4",
      zeroline: false,
      ...rate(),
      ...(i === 0 ? yTitle : {}),
    };
  });
  return layout;
}
