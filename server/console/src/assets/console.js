// The console's one script (the content security policy allows no inline script).
// * The anomaly inbox reloads when the anomalies waiting change (server-sent events).
// * The sessions page reloads every few seconds while a session runs.
// * A task's version slider navigates to that version of the graph.
"use strict";
document.addEventListener("DOMContentLoaded", () => {
  const live = document.querySelector("[data-live]");
  if (live && window.EventSource) {
    const events = new EventSource(live.dataset.live);
    events.addEventListener("changed", () => {
      events.close();
      window.location.reload();
    });
  }
  const refresh = document.querySelector("[data-refresh]");
  if (refresh) {
    window.setTimeout(() => window.location.reload(), 1000 * Number(refresh.dataset.refresh));
  }
  const slider = document.getElementById("version");
  if (slider) {
    const shown = document.getElementById("version-shown");
    slider.addEventListener("input", () => { shown.textContent = slider.value; });
    slider.addEventListener("change", () => {
      const url = new URL(window.location.href);
      url.searchParams.set("version", slider.value);
      url.searchParams.delete("at");
      window.location.assign(url.toString());
    });
  }
});
