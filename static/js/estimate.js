// Asks the server again how long the form's action will take whenever one of
// its fields changes (see annotation/views/estimates.py).
(function () {
  "use strict";
  for (const box of document.querySelectorAll("[data-estimate-url]")) {
    const form = box.closest("form");
    const text = box.querySelector(".estimate-text");
    if (!form || !text) continue;
    let timer = null;
    let asked = 0;

    async function update() {
      const mine = ++asked;
      const params = new URLSearchParams(new FormData(form));
      params.delete("csrfmiddlewaretoken");
      try {
        const response = await fetch(`${box.dataset.estimateUrl}?${params}`, {
          credentials: "same-origin",
        });
        const body = await response.json();
        if (mine !== asked) return; // a later change answered already
        text.textContent = response.ok ? body.text : `no estimate: ${body.error}`;
        text.dataset.seconds = response.ok && body.seconds != null ? body.seconds : "";
      } catch (err) {
        text.textContent = "no estimate (the server did not answer)";
      }
    }

    function changed() {
      window.clearTimeout(timer);
      timer = window.setTimeout(update, 250);
    }
    form.addEventListener("change", changed);
    form.addEventListener("input", changed);
  }
})();
