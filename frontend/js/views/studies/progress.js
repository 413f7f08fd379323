// The study's progress: runs done / total, per figure, ETA, and what is not submitted.
import { esc, fmtDuration } from "../../util.js";

export function renderProgress(el, r) {
  const p = r.progress;
  const pct = p.total ? Math.round((100 * p.done) / p.total) : 0;
  const c = p.counts;
  const eta = p.eta_seconds === null ? "unknown" : fmtDuration(p.eta_seconds);
  const missing = p.missing
    ? `<p class="muted" data-missing="${p.missing}">${p.missing} run(s) not submitted${p.missing_cpu_hours !== null ? ` (about ${p.missing_cpu_hours.toFixed(1)} CPU-hours)` : ""}.</p>`
    : "";
  el.innerHTML = `<h2>Progress</h2>
    <p class="study-count"><strong data-done>${p.done} / ${p.total}</strong> runs done · ${c.running} running · ${c.queued} queued · ${c.failed} failed · ETA ${esc(eta)}</p>
    <div class="progress" role="progressbar" aria-valuemin="0" aria-valuemax="100" aria-valuenow="${pct}"><span style="width:${pct}%"></span></div>
    ${missing}
    <ul class="study-fig-progress">${Object.entries(p.figures).map(([id, f]) => `<li><a href="#/studies/${esc(r.name)}" data-jump="fig-${esc(id)}">${esc(id)}</a> ${f.done}/${f.total}</li>`).join("")}</ul>`;
  el.querySelectorAll("[data-jump]").forEach((a) => a.addEventListener("click", (e) => {
    e.preventDefault();
    document.getElementById(a.dataset.jump)?.scrollIntoView({ behavior: "smooth" });
  }));
}
