// Polls a study's progress endpoint and updates the progress bars in place.
(function () {
  "use strict";
  const box = document.getElementById("progress");
  if (!box) return;
  const url = box.dataset.url;
  const noVideos = document.getElementById("no-videos");

  function set(id, value, text) {
    const bar = document.getElementById(id);
    const label = document.getElementById(id + "-text");
    if (bar) bar.value = value;
    if (label) label.textContent = text;
  }

  async function poll() {
    try {
      const response = await fetch(url, { credentials: "same-origin" });
      if (!response.ok) return;
      const p = await response.json();
      const d = p.dataset;
      set("dataset-progress", d.fraction,
        `${d.episodes_done} / ${d.episodes_total} episodes generated, ${d.steps_merged} steps usable`);
      const v = p.videos;
      set("video-progress", v.fraction,
        `${v.ready} / ${v.total} rendered (${v.target} planned)`);
      if (noVideos && v.ready > 0) window.location.reload();
      const finished = d.status === "ready" && v.ready + v.failed >= v.target;
      if (!finished) window.setTimeout(poll, 2000);
    } catch (err) {
      window.setTimeout(poll, 5000);
    }
  }
  window.setTimeout(poll, 2000);
})();
