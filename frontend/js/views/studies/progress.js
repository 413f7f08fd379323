// The study's progress: runs done / total, per figure, ETA, what is not submitted, and which
// code trained the finished runs (the report's "Code that trained" line).
import { html, when } from "../../html.js";
import { fmtDuration } from "../../util.js";

function missingHtml(p) {
  const cost =
    p.missing_cpu_hours === null ? "" : ` (about ${p.missing_cpu_hours.toFixed(1)} CPU-hours)`;
  const other = p.missing - p.missing_registered;
  const split = other
    ? `: ${p.missing_registered} of the registered seeds, ${other} of other seeds (post hoc only)`
    : "";
  return html`<p class="muted" data-missing="${p.missing}">${p.missing} run(s) not submitted${split}${cost}.</p>`;
}

function versionsHtml(versions) {
  const items = Object.entries(versions || {}).map(
    ([v, n]) => html`<code>${v}</code> (${n} run${n === 1 ? "" : "s"})`,
  );
  if (!items.length) return "";
  const listed = items.flatMap((x, i) => (i ? [", ", x] : [x]));
  return html`<p class="muted" data-versions>Code that trained the finished runs: ${listed}.</p>`;
}

export function progressHtml(r) {
  const p = r.progress;
  const c = p.counts;
  const pct = p.total ? Math.round((100 * p.done) / p.total) : 0;
  const eta = p.eta_seconds === null ? "unknown" : fmtDuration(p.eta_seconds);
  const figures = Object.entries(p.figures).map(
    ([id, f]) =>
      html`<li><a href="#/studies/${r.name}" data-jump="fig-${id}">${id}</a> ${f.done}/${f.total}</li>`,
  );
  return html`<h2>Progress</h2>
    <p class="study-count"><strong data-done>${p.done} / ${p.total}</strong> runs done ·
      ${c.running} running · ${c.queued} queued · ${c.failed} failed · ${c.cancelled} cancelled ·
      ETA ${eta}</p>
    <div class="progress" role="progressbar" aria-valuemin="0" aria-valuemax="100"
      aria-valuenow="${pct}"><span style="width:${pct}%"></span></div>
    ${when(p.missing, () => missingHtml(p))}
    ${versionsHtml(p.code_versions)}
    <ul class="study-fig-progress">${figures}</ul>`;
}
