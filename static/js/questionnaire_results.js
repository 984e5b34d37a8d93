// The questionnaire's results page: when the number of stored answers
// changes, the page's sections are fetched again and swapped in place.
(function () {
  "use strict";
  const live = document.getElementById("live-results");
  if (!live) return;
  let answers = live.dataset.answers;

  async function refresh() {
    const response = await fetch(window.location.href, { credentials: "same-origin" });
    if (!response.ok) return;
    const page = new DOMParser().parseFromString(await response.text(), "text/html");
    for (const id of ["results-summary", ...Array.from(document.querySelectorAll("main section[id]"), (s) => s.id)]) {
      const now = document.getElementById(id);
      const fresh = page.getElementById(id);
      if (now && fresh) now.replaceWith(fresh);
    }
  }

  async function poll() {
    try {
      const response = await fetch(live.dataset.url, { credentials: "same-origin" });
      if (response.ok) {
        const state = await response.json();
        if (String(state.answers) !== answers) {
          answers = String(state.answers);
          await refresh();
          live.dataset.answers = answers;
        }
      }
    } catch (err) {
      // the next poll tries again
    }
    window.setTimeout(poll, 3000);
  }
  window.setTimeout(poll, 3000);
})();
