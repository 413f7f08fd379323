// The Rerun viewer served from this machine: the API starts it and signs the recording's URL.
import { api } from "./api.js";

/** Whether a run records (its config's `record` field; older runs have none). */
export const records = (run) => (run?.config?.record ?? "off") !== "off";

/** `{viewer, url, recording, download, command, episode}` for one run (POST: may start it). */
export const viewerFor = (runId) => api(`/api/runs/${runId}/viewer`, { method: "POST" });

/** Open the run's recording in a new tab; the tab opens at once (popup blockers). */
export async function openInRerun(runId) {
  const tab = window.open("", "_blank");
  try {
    const { url } = await viewerFor(runId);
    if (tab) tab.location.href = url;
    else location.href = url;
  } catch (err) {
    tab?.close();
    throw err;
  }
}
