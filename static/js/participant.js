// What the annotate and question pages share.
//
// `timeOnTask`: the milliseconds a page was visible, kept in sessionStorage
// under one key so that a reload goes on counting. `track(key)` starts
// counting under `key` (the next pair's key, say); `ms()` reads the count;
// `forget()` drops it once the answer is stored.
//
// `postAnswer(url, payload, csrf)`: POSTs `payload` as JSON and resolves to
// {response, body} (body {} when the answer is no JSON). While the server
// cannot be reached or answers 5xx it tries again, 4 tries in all, 0.5, 1
// and 1.5 s apart (the server stores one copy of a repeated answer); after
// the last failed try it resolves to null.
//
// `pageControls({form, help, submit, replay, keys})`: the help overlay (its
// #help-toggle button, ? opens it, Escape or ? closes it), the form's submit,
// and the keys both pages share: Enter submits, R replays. `keys(event)`
// sees a key first and returns true when the page handled it.
(function () {
  "use strict";
  let key = null;
  let spentMs = 0;
  let visibleSince = null;
  function ms() {
    return Math.round(spentMs + (visibleSince === null ? 0 : performance.now() - visibleSince));
  }
  function track(newKey) {
    key = newKey;
    spentMs = Number(sessionStorage.getItem(key) || 0);
    visibleSince = document.visibilityState === "visible" ? performance.now() : null;
  }
  function forget() {
    if (key !== null) sessionStorage.removeItem(key);
  }
  document.addEventListener("visibilitychange", function () {
    if (document.visibilityState === "visible") {
      visibleSince = performance.now();
    } else if (visibleSince !== null) {
      spentMs += performance.now() - visibleSince;
      visibleSince = null;
      if (key !== null) sessionStorage.setItem(key, String(Math.round(spentMs)));
    }
  });
  window.addEventListener("pagehide", function () {
    if (key !== null) sessionStorage.setItem(key, String(ms()));
  });
  window.timeOnTask = { track: track, ms: ms, forget: forget };

  const TRIES = 4;
  async function post(url, payload, csrf) {
    const response = await fetch(url, {
      method: "POST",
      credentials: "same-origin",
      headers: { "Content-Type": "application/json", "X-CSRFToken": csrf },
      body: JSON.stringify(payload),
    });
    let body = {};
    try { body = await response.json(); } catch (err) { body = {}; }
    return { response: response, body: body };
  }
  window.postAnswer = async function (url, payload, csrf) {
    for (let attempt = 0; attempt < TRIES; attempt++) {
      if (attempt > 0) await new Promise((resolve) => window.setTimeout(resolve, 500 * attempt));
      try {
        const result = await post(url, payload, csrf);
        if (result.response.status < 500) return result;
      } catch (err) {
        // A network failure: send again.
      }
    }
    return null;
  };

  window.pageControls = function (page) {
    const help = page.help;
    function toggleHelp(show) {
      help.hidden = show === undefined ? !help.hidden : !show;
    }
    document.getElementById("help-toggle").addEventListener("click", () => toggleHelp());
    help.addEventListener("click", () => toggleHelp(false));
    page.form.addEventListener("submit", function (event) {
      event.preventDefault();
      page.submit();
    });
    document.addEventListener("keydown", function (event) {
      if (event.altKey || event.ctrlKey || event.metaKey) return;
      if (!help.hidden) {
        if (event.key === "Escape" || event.key === "?") { toggleHelp(false); event.preventDefault(); }
        return;
      }
      if (page.keys(event)) return;
      if (event.key === "Enter") {
        event.preventDefault();
        page.submit();
      } else if (event.key === "r" || event.key === "R") {
        event.preventDefault();
        page.replay();
      } else if (event.key === "?") {
        event.preventDefault();
        toggleHelp(true);
      } else if (event.key === "Escape") {
        toggleHelp(false);
      }
    }, true);
  };
})();
