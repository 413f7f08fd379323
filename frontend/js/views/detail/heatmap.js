// The uncertainty heatmap with its episode player, and the second run side by side.
import { api, errorMessage } from "../../api.js";
import { hasUncertainty, isPlanarTask, uncertainCritics } from "../../contract.js";
import { frameAtEpisode, loadGrids, updateGrids } from "../../grids.js";
import { html, raw, s, when } from "../../html.js";
import { emptyState, errorBox, fmtNum, PLOT_CONFIG, plotlyReady, toast } from "../../util.js";
import {
  attachMarkers,
  heatLayout,
  heatTraces,
  heatWidth,
  MARKER_LEGEND,
  panelTitle,
  restyleFrame,
} from "./heat-plot.js";

function noGridsHtml(run) {
  const c = run.config || {};
  const planar = isPlanarTask(c.task);
  if (!hasUncertainty(c.critic)) {
    return emptyState(
      `No uncertainty for the ${c.critic} critic`,
      html`<p>This critic has no predictive variance, so this run records no σ grids. Launch the same
        config with one of ${uncertainCritics().map((k) => html`<code>${k}</code> `)}
        (<a href="#/new?from=${run.id}">clone it</a>) to see the map.</p>`.text,
    );
  }
  let why = html`3-D tasks record a grid every <code>grid_every</code> = ${c.grid_every} episodes.`;
  if (planar)
    why =
      "2-D tasks record one grid per training episode; the first appears when the first episode ends.";
  if (c.grid_every === 0 && !planar) {
    why = html`This run has <code>grid_every = 0</code>, so it records no grids. Launch a run with
      <code>grid_every &gt; 0</code> (or a 2-D task) to see the map.`;
  }
  const queued = run.status === "queued" ? " The run is still queued." : "";
  return emptyState("No uncertainty grids yet", html`<p>${why}${queued}</p>`.text);
}

function panelHtml(id, label, width, hidden) {
  return html`<div class="card heat-panel"${raw(hidden ? ' id="heat-2-panel" hidden' : "")}>
    <div class="heat-box" style="width:${width}px">
      <div class="heat-plot" id="${id}" role="img" aria-label="${label}"></div>
      <span class="marker m-init" hidden></span><span class="marker m-goal" hidden></span></div>
    ${MARKER_LEGEND}</div>`;
}

function shellHtml(set, { frame, run }) {
  const flat = !set.finite || set.zmax - set.zmin < 1e-8;
  const same = set.finite
    ? `σ is the same everywhere in these grids (${fmtNum(set.zmin)}).`
    : "These grids hold no finite σ values.";
  const nnHint = hasUncertainty(run.config?.critic)
    ? ""
    : `The ${run.config?.critic} critic has no predictive variance; use ${uncertainCritics().join(", ")}.`;
  const width = heatWidth(set.grids[0]);
  const n = set.grids.length;
  const obstacle = set.grids.some((g) => g.obstacle) ? "; black: obstacle" : "";
  return html`<div class="card player" role="group" aria-label="Episode player">
      <button type="button" class="btn btn-sm" id="play-btn" aria-label="Play">▶ Play</button>
      <input type="range" id="ep-slider" min="0" max="${n - 1}" step="1" value="${frame}" aria-label="Episode">
      <span class="ep-label" id="ep-label"></span>
      <label class="small muted">speed <select id="play-speed"><option value="400">slow</option>
        <option value="150" selected>normal</option><option value="50">fast</option></select></label>
    </div>
    ${when(flat, () => html`<p class="notice small">${same} ${nnHint}</p>`)}
    <div class="heat-wrap">
      ${panelHtml("heat-1", `Uncertainty heatmap of run ${run.id}`, width, false)}
      ${panelHtml("heat-2", "Uncertainty heatmap of the second run", width, true)}
    </div>
    <p class="muted small">Colour range fixed over all ${n} grid${s(n)} of each run
      (σ ${fmtNum(set.zmin)} – ${fmtNum(set.zmax)}), so frames are comparable. Blue: initial gripper position;
      red: the goal chosen for that episode${obstacle}.</p>`;
}

// The section's parts: `h` = {$, store, body, runId, heat1, heat2} (heat1/heat2: the plot divs).
const currentGrid = (store) => {
  const { grids, frame } = store.get();
  return grids?.grids[frame];
};

function updateLabel({ $, store }) {
  const { grids, frame } = store.get();
  const lab = $("#ep-label");
  if (lab)
    lab.textContent = `episode ${grids.grids[frame].episode} · frame ${frame + 1}/${grids.grids.length}`;
}

function renderShell(h) {
  const { grids: set, run } = h.store.get();
  if (!set?.grids.length) {
    h.body.innerHTML = noGridsHtml(run);
    h.heat1 = h.heat2 = null;
    return;
  }
  h.body.innerHTML = shellHtml(set, h.store.get()).text;
  h.heat1 = h.$("#heat-1");
  h.heat2 = h.$("#heat-2");
  if (!set.grids.some((x) => x.obstacle))
    for (const k of h.body.querySelectorAll(".obst-key")) k.hidden = true;
  const g = currentGrid(h.store);
  const config = { ...PLOT_CONFIG, responsive: true };
  Plotly.newPlot(h.heat1, heatTraces(set, g), heatLayout(g, panelTitle(run, set)), config);
  attachMarkers(h.heat1, () => currentGrid(h.store));
  if (h.store.get("other")) drawOther(h, true);
  h.$("#ep-slider").addEventListener("input", (e) => {
    h.store.set({ follow: false });
    stopPlay(h);
    showFrame(h, Number(e.target.value));
  });
  h.$("#play-btn").addEventListener("click", () =>
    h.store.get("playing") ? stopPlay(h) : startPlay(h),
  );
  h.$("#play-speed").addEventListener("change", () => {
    if (!h.store.get("playing")) return;
    stopPlay(h);
    startPlay(h);
  });
  updateLabel(h);
}

/** The second run's panel at the episode of the first run's frame. */
function drawOther(h, fresh) {
  const panel = h.$("#heat-2-panel");
  if (!panel) return;
  const { other, otherId, otherRun } = h.store.get();
  if (!other?.grids.length) {
    panel.hidden = !otherId;
    if (otherId && h.heat2) {
      h.heat2.innerHTML =
        html`<div class="empty-state compact"><h2>Run #${otherId} has no grids</h2>
        <p>Pick a run with a Bayesian critic that has trained at least one episode.</p></div>`.text;
    }
    return;
  }
  panel.hidden = false;
  const otherFrame = () => {
    const st = h.store.get();
    return st.other?.grids[frameAtEpisode(st.other, st.grids.grids[st.frame].episode)];
  };
  const g = otherFrame();
  if (fresh || !h.heat2.data) {
    h.heat2.innerHTML = "";
    Plotly.newPlot(
      h.heat2,
      heatTraces(other, g),
      heatLayout(g, panelTitle(otherRun, other)),
      PLOT_CONFIG,
    );
    attachMarkers(h.heat2, otherFrame);
  } else {
    restyleFrame(h.heat2, g);
  }
  h.heat2.dataset.episode = String(g.episode);
}

function showFrame(h, i) {
  const set = h.store.get("grids");
  if (!set || !h.heat1) return;
  const frame = Math.max(0, Math.min(set.grids.length - 1, i));
  h.store.set({ frame });
  restyleFrame(h.heat1, set.grids[frame]);
  h.heat1.dataset.frame = String(frame);
  if (h.store.get("other")) drawOther(h, false);
  const sl = h.$("#ep-slider");
  if (sl && Number(sl.value) !== frame) sl.value = String(frame);
  updateLabel(h);
}

function setPlayButton({ $ }, playing) {
  const b = $("#play-btn");
  if (!b) return;
  b.textContent = playing ? "❚❚ Pause" : "▶ Play";
  b.setAttribute("aria-label", playing ? "Pause" : "Play");
}

function startPlay(h) {
  const set = h.store.get("grids");
  if (!set) return;
  if (h.store.get("frame") >= set.grids.length - 1) showFrame(h, 0);
  const ms = Number(h.$("#play-speed")?.value) || 150;
  setPlayButton(h, true);
  const timer = setInterval(() => {
    const { frame, grids } = h.store.get();
    if (frame >= grids.grids.length - 1) stopPlay(h);
    else showFrame(h, frame + 1);
  }, ms);
  h.store.set({ playing: timer });
}

function stopPlay(h) {
  const timer = h.store.get("playing");
  if (timer) clearInterval(timer);
  h.store.set({ playing: null });
  setPlayButton(h, false);
}

async function init(h) {
  try {
    const grids = await loadGrids(h.runId);
    h.store.set({ grids, frame: grids.grids.length ? grids.grids.length - 1 : 0 });
    renderShell(h);
  } catch (err) {
    const hint = "The grids come from <code>GET /api/runs/{id}/grids?full=1</code>.";
    h.body.innerHTML = errorBox(errorMessage(err), hint);
  }
}

/** New grids of a training run: follow the latest frame unless the user moved the slider. */
async function refresh(h) {
  const old = h.store.get("grids");
  if (!old) return;
  const had = old.grids.length;
  const atEnd = h.store.get("frame") >= had - 1;
  const { set, added } = await updateGrids(h.runId);
  if (!added) return;
  h.store.set({ grids: set });
  if (!had || !h.heat1) {
    h.store.set({ frame: set.grids.length - 1 });
    renderShell(h);
    return;
  }
  const sl = h.$("#ep-slider");
  if (sl) sl.max = String(set.grids.length - 1);
  if (set.zmin !== old.zmin || set.zmax !== old.zmax) {
    Plotly.restyle(h.heat1, { zmin: [set.zmin], zmax: [set.zmax] }, [0]);
  }
  const { follow, playing } = h.store.get();
  if (atEnd && follow && !playing) showFrame(h, set.grids.length - 1);
  else updateLabel(h);
}

async function pickOther(h, id) {
  h.store.set({ otherId: id, other: null, otherRun: null });
  if (h.heat2 && plotlyReady()) Plotly.purge(h.heat2);
  if (!id) {
    const p = h.$("#heat-2-panel");
    if (p) p.hidden = true;
    return;
  }
  try {
    const [other, otherRun] = await Promise.all([loadGrids(id), api(`/api/runs/${id}`)]);
    h.store.set({ other, otherRun });
    drawOther(h, true);
  } catch (err) {
    toast(`Run #${id}: ${errorMessage(err)}`, "error");
  }
}

/** The heatmap section: reads and writes `grids`, `frame`, `playing`, `follow`, `other*` in the store. */
export function mountHeatmap($, store) {
  const h = {
    $,
    store,
    body: $("#heat-body"),
    runId: store.get("run").id,
    heat1: null,
    heat2: null,
  };
  return {
    init: () => init(h),
    refresh: () => refresh(h),
    pickOther: (id) => pickOther(h, id),
    stopPlay: () => stopPlay(h),
  };
}
