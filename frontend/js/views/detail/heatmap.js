// The uncertainty heatmap with its episode player, and the second run side by side.
import { api, errorMessage } from "../../api.js";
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
  const planar = String(c.task).endsWith("_2d");
  if (c.critic === "nn") {
    return emptyState(
      "No uncertainty for the nn critic",
      html`<p>A plain MLP critic has no predictive variance, so this run records no σ grids. Launch the same
        config with <code>mc_dropout</code>, <code>ensemble</code> or <code>concrete_dropout</code>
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
  const nnHint =
    run.config?.critic === "nn"
      ? "The plain nn critic has no predictive variance; use mc_dropout, ensemble or concrete_dropout."
      : "";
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

/** The heatmap section: reads and writes `grids`, `frame`, `playing`, `follow`, `other*` in the store. */
export function mountHeatmap($, store) {
  const body = $("#heat-body");
  const runId = store.get("run").id;
  let heatEl = null;
  let heatEl2 = null;
  const grid = () => {
    const { grids, frame } = store.get();
    return grids?.grids[frame];
  };

  function updateLabel() {
    const { grids, frame } = store.get();
    const lab = $("#ep-label");
    if (lab)
      lab.textContent = `episode ${grids.grids[frame].episode} · frame ${frame + 1}/${grids.grids.length}`;
  }

  function renderShell() {
    const { grids: set, run } = store.get();
    if (!set?.grids.length) {
      body.innerHTML = noGridsHtml(run);
      heatEl = heatEl2 = null;
      return;
    }
    body.innerHTML = shellHtml(set, store.get()).text;
    heatEl = $("#heat-1");
    heatEl2 = $("#heat-2");
    if (!set.grids.some((x) => x.obstacle))
      for (const k of body.querySelectorAll(".obst-key")) k.hidden = true;
    const g = grid();
    Plotly.newPlot(heatEl, heatTraces(set, g), heatLayout(g, panelTitle(run, set)), {
      ...PLOT_CONFIG,
      responsive: true,
    });
    attachMarkers(heatEl, grid);
    if (store.get("other")) drawOther(true);
    $("#ep-slider").addEventListener("input", (e) => {
      store.set({ follow: false });
      stopPlay();
      showFrame(Number(e.target.value));
    });
    $("#play-btn").addEventListener("click", () =>
      store.get("playing") ? stopPlay() : startPlay(),
    );
    $("#play-speed").addEventListener("change", () => {
      if (!store.get("playing")) return;
      stopPlay();
      startPlay();
    });
    updateLabel();
  }

  function drawOther(fresh) {
    const panel = $("#heat-2-panel");
    if (!panel) return;
    const { other, otherId, otherRun, grids, frame } = store.get();
    if (!other?.grids.length) {
      panel.hidden = !otherId;
      if (otherId && heatEl2) {
        heatEl2.innerHTML =
          html`<div class="empty-state compact"><h2>Run #${otherId} has no grids</h2>
          <p>Pick a run with a Bayesian critic that has trained at least one episode.</p></div>`.text;
      }
      return;
    }
    panel.hidden = false;
    const otherFrame = () => {
      const st = store.get();
      return st.other?.grids[frameAtEpisode(st.other, st.grids.grids[st.frame].episode)];
    };
    const g = other.grids[frameAtEpisode(other, grids.grids[frame].episode)];
    if (fresh || !heatEl2.data) {
      heatEl2.innerHTML = "";
      Plotly.newPlot(
        heatEl2,
        heatTraces(other, g),
        heatLayout(g, panelTitle(otherRun, other)),
        PLOT_CONFIG,
      );
      attachMarkers(heatEl2, otherFrame);
    } else {
      restyleFrame(heatEl2, g);
    }
    heatEl2.dataset.episode = String(g.episode);
  }

  function showFrame(i) {
    const set = store.get("grids");
    if (!set || !heatEl) return;
    const frame = Math.max(0, Math.min(set.grids.length - 1, i));
    store.set({ frame });
    restyleFrame(heatEl, set.grids[frame]);
    heatEl.dataset.frame = String(frame);
    if (store.get("other")) drawOther(false);
    const sl = $("#ep-slider");
    if (sl && Number(sl.value) !== frame) sl.value = String(frame);
    updateLabel();
  }

  function setPlayButton(playing) {
    const b = $("#play-btn");
    if (!b) return;
    b.textContent = playing ? "❚❚ Pause" : "▶ Play";
    b.setAttribute("aria-label", playing ? "Pause" : "Play");
  }
  function startPlay() {
    const set = store.get("grids");
    if (!set) return;
    if (store.get("frame") >= set.grids.length - 1) showFrame(0);
    const ms = Number($("#play-speed")?.value) || 150;
    setPlayButton(true);
    const timer = setInterval(() => {
      const { frame, grids } = store.get();
      if (frame >= grids.grids.length - 1) stopPlay();
      else showFrame(frame + 1);
    }, ms);
    store.set({ playing: timer });
  }
  function stopPlay() {
    const timer = store.get("playing");
    if (timer) clearInterval(timer);
    store.set({ playing: null });
    setPlayButton(false);
  }

  async function init() {
    try {
      const grids = await loadGrids(runId);
      store.set({ grids, frame: grids.grids.length ? grids.grids.length - 1 : 0 });
      renderShell();
    } catch (err) {
      body.innerHTML = errorBox(
        errorMessage(err),
        "The grids come from <code>GET /api/runs/{id}/grids?full=1</code>.",
      );
    }
  }

  async function refresh() {
    const old = store.get("grids");
    if (!old) return;
    const had = old.grids.length;
    const atEnd = store.get("frame") >= had - 1;
    const { set, added } = await updateGrids(runId);
    if (!added) return;
    const rescaled = set.zmin !== old.zmin || set.zmax !== old.zmax;
    store.set({ grids: set });
    if (!had || !heatEl) {
      store.set({ frame: set.grids.length - 1 });
      renderShell();
      return;
    }
    const sl = $("#ep-slider");
    if (sl) sl.max = String(set.grids.length - 1);
    if (rescaled) Plotly.restyle(heatEl, { zmin: [set.zmin], zmax: [set.zmax] }, [0]);
    const { follow, playing } = store.get();
    if (atEnd && follow && !playing) showFrame(set.grids.length - 1);
    else updateLabel();
  }

  async function pickOther(id) {
    store.set({ otherId: id, other: null, otherRun: null });
    if (heatEl2 && plotlyReady()) Plotly.purge(heatEl2);
    if (!id) {
      const p = $("#heat-2-panel");
      if (p) p.hidden = true;
      return;
    }
    try {
      const [other, otherRun] = await Promise.all([loadGrids(id), api(`/api/runs/${id}`)]);
      store.set({ other, otherRun });
      drawOther(true);
    } catch (err) {
      toast(`Run #${id}: ${errorMessage(err)}`, "error");
    }
  }

  return { init, refresh, pickOther, stopPlay };
}
