// Studies (#/studies, #/studies/<name>): a paper's experiments drawn live from the database
// in the paper's layout. Every number (bands, statistics, intervals, verdicts) comes from
// GET /api/studies/<name>, computed server-side by the same code as `ugarl study report`.
// Components: progress.js, claims.js (verdicts and per-figure claims), curves.js (curves and
// small multiples), heatmaps.js (Fig. 3a / 5a grids), table.js (Table I).
import { api, errorMessage } from "../../api.js";
import { html, raw, setHtml } from "../../html.js";
import { onRun } from "../../sse.js";
import { createStore } from "../../store.js";
import { emptyState, errorBox, throttle, toast } from "../../util.js";
import { renderClaims, verdictsHtml } from "./claims.js";
import { renderCurves } from "./curves.js";
import { renderHeatmaps } from "./heatmaps.js";
import { progressHtml } from "./progress.js";
import { tableHtml } from "./table.js";

export async function mount(el, ctx) {
  return ctx.params.name ? mountStudy(el, ctx.params.name, ctx) : mountList(el);
}

function studyCard(s) {
  if (s.error)
    return html`<div class="card card-pad"><h2>${s.name}</h2>${raw(errorBox(s.error))}</div>`;
  return html`<a class="card card-pad study-card" href="#/studies/${s.name}" data-study="${s.name}">
      <h2>${s.title}</h2>
      <p>${s.done} / ${s.total} runs done · ${s.figures.length} figures · ${s.claims} claims</p>
    </a>`;
}

async function mountList(el) {
  const data = await api("/api/studies");
  if (!data.studies.length) {
    el.innerHTML = emptyState("No studies", "<p>Add a study file under <code>studies/</code>.</p>");
    return () => {};
  }
  setHtml(
    el,
    html`<div class="page-head"><div><h1>Studies</h1>
        <p class="muted">A paper's figures and claims as data (<code>studies/*.toml</code>), run
        through the API and checked with intervals over seeds.</p></div></div>
      <div class="study-list">${data.studies.map(studyCard)}</div>`,
  );
  return () => {};
}

function shellHtml(name) {
  return html`<div class="page-head study-head">
      <div><p class="crumbs"><a href="#/studies">Studies</a></p><h1 id="study-title">${name}</h1></div>
      <div class="page-actions">
        <button class="btn btn-primary" type="button" id="study-launch">Launch missing runs</button>
      </div>
    </div>
    <section id="study-progress" class="card card-pad" aria-label="Progress"></section>
    <section id="study-verdicts" class="card card-pad" aria-label="Claims"></section>
    <div id="study-figures"></div>`;
}

function figureShell(f) {
  return html`<section class="card card-pad study-figure" id="fig-${f.id}" data-figure="${f.id}"
      data-kind="${f.kind}"><h2>${f.title}</h2><p class="muted fig-meta"></p>
      <div class="fig-body"></div><div class="fig-claims"></div></section>`;
}

function figureMeta(f) {
  const budgets = f.budgets.map((b) => `${b.task} ${b.steps.toLocaleString("en")} steps`);
  const seeds = f.seeds_finished.join(", ") || "none yet";
  return `Budget: ${budgets.join(", ")}. Finished runs: ${f.runs_finished} / ${f.runs_total}; seeds: ${seeds}.`;
}

/** Draw every figure of the result (the figure shells are built once). */
function renderFigures(root, r) {
  if (!root.childElementCount) setHtml(root, html`${r.figures.map(figureShell)}`);
  for (const f of r.figures) {
    const sec = root.querySelector(`[data-figure="${CSS.escape(f.id)}"]`);
    sec.querySelector(".fig-meta").textContent = figureMeta(f);
    const body = sec.querySelector(".fig-body");
    if (f.kind === "heatmaps") renderHeatmaps(body, f);
    else if (f.kind === "table") setHtml(body, tableHtml(f));
    else renderCurves(body, f);
    renderClaims(
      sec.querySelector(".fig-claims"),
      r.claims.filter((c) => c.figure === f.id),
    );
  }
}

/** Links with data-jump scroll to their figure instead of navigating. */
function wireJumps(root) {
  root.addEventListener("click", (e) => {
    const a = e.target.closest("[data-jump]");
    if (!a) return;
    e.preventDefault();
    document.getElementById(a.dataset.jump)?.scrollIntoView({ behavior: "smooth" });
  });
}

function wireLaunch(el, name, load) {
  const btn = el.querySelector("#study-launch");
  btn.addEventListener("click", async () => {
    btn.disabled = true;
    try {
      const res = await api(`/api/studies/${encodeURIComponent(name)}/launch`, { method: "POST" });
      const n = res.runs.length;
      toast(n ? `${n} run(s) queued` : "Every run of the study is already there", "info");
      await load();
    } catch (err) {
      toast(errorMessage(err), "error", 8000);
    } finally {
      btn.disabled = false;
    }
  });
}

async function mountStudy(el, name, ctx) {
  const store = createStore({ result: null });
  setHtml(el, shellHtml(name));
  wireJumps(el);
  store.subscribe(["result"], ({ result: r }) => {
    el.querySelector("#study-title").textContent = r.title;
    setHtml(el.querySelector("#study-progress"), progressHtml(r));
    setHtml(el.querySelector("#study-verdicts"), verdictsHtml(r));
    renderFigures(el.querySelector("#study-figures"), r);
  });
  const load = async () => {
    try {
      const result = await api(`/api/studies/${encodeURIComponent(name)}`);
      if (ctx.isCurrent()) store.set({ result });
    } catch (err) {
      if (!store.get("result")) throw err;
      toast(errorMessage(err), "error");
    }
  };
  await load();
  wireLaunch(el, name, load);
  // Live: a run of the study changed -> recompute (at most every 3 s).
  const refresh = throttle(() => {
    load();
  }, 3000);
  const off = onRun((run) => {
    if ((run.tags || []).includes(`study:${name}`)) refresh();
  });
  return () => {
    refresh.cancel();
    off();
  };
}
