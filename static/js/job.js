// Polls a job's status and updates the page while it runs.
(function () {
  "use strict";
  const box = document.getElementById("job");
  if (!box) return;
  const url = box.dataset.url;
  const el = (id) => document.getElementById(id);

  // "about 4 min left" from the server's extrapolation of the progress.
  function remaining(seconds) {
    if (seconds === null || seconds === undefined) return "";
    if (seconds < 90) return "about " + Math.max(1, Math.round(seconds)) + " s left";
    if (seconds < 5400) return "about " + Math.round(seconds / 60) + " min left";
    return "about " + (seconds / 3600).toFixed(1) + " h left";
  }

  async function poll() {
    let s;
    try {
      const response = await fetch(url, { credentials: "same-origin" });
      if (!response.ok) throw new Error(String(response.status));
      s = await response.json();
    } catch (err) {
      window.setTimeout(poll, 5000);
      return;
    }
    el("job-status").textContent = s.status;
    el("job-progress").value = s.progress;
    el("job-progress-text").textContent = s.progress_text;
    el("job-remaining").textContent = remaining(s.remaining_s);
    el("job-log").textContent = s.log;
    el("job-metrics").textContent = JSON.stringify(s.metrics, null, 2);
    if (s.error) { el("job-error").textContent = s.error; el("job-error").hidden = false; }
    if (s.curves_url) {
      const img = el("job-curves");
      if (img.getAttribute("src") !== s.curves_url) img.setAttribute("src", s.curves_url);
      img.hidden = false;
      el("job-curves-none").hidden = true;
    }
    if (s.finished) {
      if (!box.dataset.reloaded) { box.dataset.reloaded = "1"; window.location.reload(); }
      return;
    }
    window.setTimeout(poll, 1500);
  }
  window.setTimeout(poll, 1000);
})();
