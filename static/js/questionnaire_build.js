// The questionnaire's admin page: follows the rendering job until it ends.
(function () {
  "use strict";
  const box = document.getElementById("build-state");
  if (!box || box.dataset.status !== "building") return;
  const el = (id) => document.getElementById(id);

  async function poll() {
    let s;
    try {
      const response = await fetch(box.dataset.url, { credentials: "same-origin" });
      if (!response.ok) throw new Error(String(response.status));
      s = await response.json();
    } catch (err) {
      window.setTimeout(poll, 5000);
      return;
    }
    el("questionnaire-status").textContent = s.status_text;
    if (s.job) {
      el("build-progress").value = s.job.progress;
      el("build-progress-text").textContent =
        s.video_sets + " of " + s.total_sets + " video sets" + (s.job.progress_text ? " · " + s.job.progress_text : "");
      if (s.job.error) { el("build-error").textContent = s.job.error; el("build-error").hidden = false; }
    }
    if (s.status !== "building") {
      window.location.reload();
      return;
    }
    if (s.job && ["failed", "cancelled"].includes(s.job.status)) {
      el("questionnaire-status").textContent = "rendering " + s.job.status;
      return;
    }
    window.setTimeout(poll, 1500);
  }
  window.setTimeout(poll, 1000);
})();
