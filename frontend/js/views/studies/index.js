// Studies (#/studies, #/studies/<name>): a paper's experiments drawn live from the database in
// the paper's layout. Every number (bands, statistics, intervals, verdicts) comes from
// GET /api/studies/<name>, computed server-side by the same code as `ugarl study report`.
import { api, errorMessage } from "../../api.js";
import { onRun } from "../../sse.js";
import { esc, errorBox, emptyState, throttle, toast } from "../../util.js";
import { renderProgress } from "./progress.js";
import { renderCurves } from "./curves.js";
import { renderHeatmaps } from "./heatmaps.js";
import { renderClaims, verdictBadge } from "./claims.js";
import { renderTable } from "./table.js";

/** The page's one piece of state: the last study result and the figure elements drawn. */
function createStore() {
  let result = null;
  const listeners = new Set();
  return {
    get: () => result,
    set(next) { result = next; listeners.forEach((fn) => fn(result)); },
    subscribe(fn) { listeners.add(fn); return () => listeners.delete(fn); },
  };
}

export async function mount(el, ctx) {
  const name = ctx.params.name;
  if (!name) return mountList(el);
  return mountStudy(el, name, ctx);
}

async function mountList(el) {
  const data = await api("/api/studies");
  if (!data.studies.length) {
    el.innerHTML = emptyState("No studies", "<p>Add a study file under <code>studies/</code>.</p>");
    return () => {};
  }
  el.innerHTML = `<div class="page-head"><h1>Studies</h1><p class="muted">A paper's figures and claims as data (<code>studies/*.toml</code>), run through the API and checked with intervals over seeds.</p></div>
    <div class="study-list">${data.studies.map((s) => s.error
      ? `<div class="card card-pad"><h2>${esc(s.name)}</h2>${errorBox(s.error)}</div>`
      : `<a class="card card-pad study-card" href="#/studies/${esc(s.name)}" data-study="${esc(s.name)}"><h2>${esc(s.title)}</h2>
          <p>${s.done} / ${s.total} runs done · ${s.figures.length} figures · ${s.claims} claims</p></a>`).join("")}</div>`;
  return () => {};
}

async function mountStudy(el, name, ctx) {
  const store = createStore();
  el.innerHTML = `<div class="page-head study-head"><div><p class="crumbs"><a href="#/studies">Studies</a></p><h1 id="study-title">${esc(name)}</h1></div>
      <div class="study-actions"><button class="btn btn-primary" type="button" id="study-launch">Launch missing runs</button></div></div>
    <section id="study-progress" class="card card-pad" aria-label="Progress"></section>
    <section id="study-verdicts" class="card card-pad" aria-label="Verdicts"></section>
    <div id="study-figures"></div>`;
  const figuresEl = el.querySelector("#study-figures");
  let drawn = false;

  store.subscribe((r) => {
    el.querySelector("#study-title").textContent = r.title;
    renderProgress(el.querySelector("#study-progress"), r);
    renderVerdicts(el.querySelector("#study-verdicts"), r);
    if (!drawn) {
      figuresEl.innerHTML = r.figures.map((f) => `<section class="card card-pad study-figure" id="fig-${esc(f.id)}" data-figure="${esc(f.id)}" data-kind="${esc(f.kind)}">
          <h2>${esc(f.title)}</h2><p class="muted fig-meta"></p><div class="fig-body"></div><div class="fig-claims"></div></section>`).join("");
      drawn = true;
    }
    for (const f of r.figures) {
      const sec = figuresEl.querySelector(`[data-figure="${CSS.escape(f.id)}"]`);
      const budgets = f.budgets.map((b) => `${b.task} ${b.steps.toLocaleString("en")} steps`).join(", ");
      sec.querySelector(".fig-meta").textContent = `Budget: ${budgets}. Finished runs: ${f.runs_finished} / ${f.runs_total}; seeds: ${f.seeds_finished.join(", ") || "none yet"}.`;
      const body = sec.querySelector(".fig-body");
      if (f.kind === "heatmaps") renderHeatmaps(body, f);
      else if (f.kind === "table") renderTable(body, f);
      else renderCurves(body, f);
      renderClaims(sec.querySelector(".fig-claims"), r.claims.filter((c) => c.figure === f.id));
    }
  });

  const load = async () => {
    try {
      const r = await api(`/api/studies/${encodeURIComponent(name)}`);
      if (ctx.isCurrent()) store.set(r);
    } catch (err) {
      if (!store.get()) throw err;
      toast(errorMessage(err), "error");
    }
  };
  await load();

  const launchBtn = el.querySelector("#study-launch");
  launchBtn.addEventListener("click", async () => {
    launchBtn.disabled = true;
    try {
      const res = await api(`/api/studies/${encodeURIComponent(name)}/launch`, { method: "POST" });
      toast(res.runs.length ? `${res.runs.length} run(s) queued` : "Every run of the study is already there", "info");
      await load();
    } catch (err) {
      toast(errorMessage(err), "error", 8000);
    } finally {
      launchBtn.disabled = false;
    }
  });

  // Live: a run of the study changed -> recompute (at most every 3 s).
  const refresh = throttle(() => { load(); }, 3000);
  const off = onRun((run) => {
    if ((run.tags || []).includes(`study:${name}`)) refresh();
  });
  return () => { refresh.cancel(); off(); };
}

function renderVerdicts(el, r) {
  el.innerHTML = `<h2>Claims</h2>
    <table class="table study-verdicts"><thead><tr><th>claim</th><th>figure</th><th>verdict</th><th>statistic</th></tr></thead><tbody>
    ${r.claims.map((c) => `<tr data-claim="${esc(c.id)}"><td><a href="#/studies/${esc(r.name)}" data-jump="fig-${esc(c.figure)}">${esc(c.text)}</a></td><td>${esc(c.figure)}</td><td>${verdictBadge(c.verdict)}</td><td><code>${esc(c.statistic)}</code></td></tr>`).join("")}
    </tbody></table>`;
  el.querySelectorAll("[data-jump]").forEach((a) => a.addEventListener("click", (e) => {
    e.preventDefault();
    document.getElementById(a.dataset.jump)?.scrollIntoView({ behavior: "smooth" });
  }));
}
