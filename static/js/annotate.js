// The annotate page: keyboard labelling, idempotent submit, time on task.
(function () {
  "use strict";
  const root = document.getElementById("annotate");
  if (!root) return;
  const assignment = Number(root.dataset.assignment);
  const submitUrl = root.dataset.submitUrl;
  const video = document.getElementById("pair-video");
  const form = document.getElementById("labels");
  const rows = Array.from(form.querySelectorAll(".attribute-row"));
  const submitButton = document.getElementById("submit");
  const errorBox = document.getElementById("submit-error");
  const help = document.getElementById("help");
  const csrf = document.querySelector("input[name=csrfmiddlewaretoken]").value;
  const CHOICE_KEYS = { ArrowLeft: "left", ArrowDown: "equal", ArrowRight: "right" };
  let focused = 0;
  let sending = false;

  // --- a submit token per assignment, kept across reloads -----------------
  function randomToken() {
    const bytes = new Uint8Array(16);
    window.crypto.getRandomValues(bytes);
    return Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
  }
  const tokenKey = "submit-token-" + assignment;
  let submitToken = sessionStorage.getItem(tokenKey);
  if (!submitToken) {
    submitToken = randomToken();
    sessionStorage.setItem(tokenKey, submitToken);
  }

  // --- time on task: only while the page is visible, across reloads -------
  const timeKey = "time-on-task-" + assignment;
  let spentMs = Number(sessionStorage.getItem(timeKey) || 0);
  let visibleSince = document.visibilityState === "visible" ? performance.now() : null;
  function timeOnTask() {
    return Math.round(spentMs + (visibleSince === null ? 0 : performance.now() - visibleSince));
  }
  document.addEventListener("visibilitychange", function () {
    if (document.visibilityState === "visible") {
      visibleSince = performance.now();
    } else if (visibleSince !== null) {
      spentMs += performance.now() - visibleSince;
      visibleSince = null;
      sessionStorage.setItem(timeKey, String(Math.round(spentMs)));
    }
  });
  window.addEventListener("pagehide", function () {
    sessionStorage.setItem(timeKey, String(timeOnTask()));
  });

  // --- video ---------------------------------------------------------------
  function replay() {
    video.currentTime = 0;
    video.play().catch(function () {});
  }
  document.getElementById("replay").addEventListener("click", replay);
  root.querySelectorAll(".speed button").forEach(function (button) {
    button.addEventListener("click", function () {
      video.playbackRate = Number(button.dataset.rate);
      root.querySelectorAll(".speed button").forEach((b) => b.classList.toggle("active", b === button));
    });
  });
  video.play().catch(function () {});

  // --- attribute rows ------------------------------------------------------
  function focusRow(index) {
    focused = (index + rows.length) % rows.length;
    rows.forEach((row, i) => row.classList.toggle("focused", i === focused));
    rows[focused].focus({ preventScroll: false });
  }
  function choose(row, value) {
    const input = row.querySelector("input[value=" + value + "]");
    input.checked = true;
    row.classList.add("answered");
  }
  rows.forEach(function (row, i) {
    row.addEventListener("click", function () { focusRow(i); });
    row.querySelectorAll("input").forEach(function (input) {
      input.addEventListener("change", function () { row.classList.add("answered"); });
    });
    const toggle = row.querySelector(".definition-toggle");
    const text = row.querySelector(".definition");
    toggle.addEventListener("click", function (event) {
      event.stopPropagation();
      text.hidden = !text.hidden;
      toggle.setAttribute("aria-expanded", String(!text.hidden));
    });
  });
  focusRow(0);

  function unanswered() {
    return rows.filter((row) => !row.querySelector("input:checked"));
  }

  // --- help overlay --------------------------------------------------------
  function toggleHelp(show) {
    help.hidden = show === undefined ? !help.hidden : !show;
  }
  document.getElementById("help-toggle").addEventListener("click", () => toggleHelp());
  help.addEventListener("click", () => toggleHelp(false));

  // --- submit --------------------------------------------------------------
  function showError(message) {
    errorBox.textContent = message;
    errorBox.hidden = false;
  }

  async function send(labels, attempt) {
    const response = await fetch(submitUrl, {
      method: "POST",
      credentials: "same-origin",
      headers: { "Content-Type": "application/json", "X-CSRFToken": csrf },
      body: JSON.stringify({
        assignment: assignment,
        labels: labels,
        submit_token: submitToken,
        time_on_task_ms: timeOnTask(),
      }),
    });
    let body = {};
    try { body = await response.json(); } catch (err) { body = {}; }
    return { response: response, body: body };
  }

  async function submit() {
    if (sending) return;
    const missing = unanswered();
    if (missing.length) {
      showError("Choose Left side, Equal or Right side for: " +
        missing.map((row) => row.querySelector("legend").firstChild.textContent.trim()).join(", "));
      focusRow(rows.indexOf(missing[0]));
      return;
    }
    const labels = {};
    rows.forEach(function (row) {
      labels[row.dataset.attribute] = row.querySelector("input:checked").value;
    });
    sending = true;
    submitButton.disabled = true;
    submitButton.textContent = "Saving …";
    errorBox.hidden = true;
    for (let attempt = 0; attempt < 4; attempt++) {
      try {
        const { response, body } = await send(labels, attempt);
        if (response.ok && body.stored) {
          sessionStorage.removeItem(tokenKey);
          sessionStorage.removeItem(timeKey);
          window.location.assign(body.next_url);
          return;
        }
        if (response.status === 409 && body.next_url) {
          showError(body.error);
          window.setTimeout(() => window.location.assign(body.next_url), 1500);
          return;
        }
        if (response.status < 500) {
          showError(body.error || "The server refused the labels (" + response.status + ").");
          break;
        }
      } catch (err) {
        // A network failure: resend with the same token, the server stores one.
      }
      await new Promise((resolve) => window.setTimeout(resolve, 500 * (attempt + 1)));
      if (attempt === 3) showError("Could not reach the server; your labels are not saved yet. Try again.");
    }
    sending = false;
    submitButton.disabled = false;
    submitButton.textContent = "Submit (Enter)";
  }

  form.addEventListener("submit", function (event) {
    event.preventDefault();
    submit();
  });

  // --- keyboard ------------------------------------------------------------
  document.addEventListener("keydown", function (event) {
    if (event.altKey || event.ctrlKey || event.metaKey) return;
    if (!help.hidden) {
      if (event.key === "Escape" || event.key === "?") { toggleHelp(false); event.preventDefault(); }
      return;
    }
    if (event.key in CHOICE_KEYS) {
      event.preventDefault();
      choose(rows[focused], CHOICE_KEYS[event.key]);
      const next = unanswered();
      if (next.length) focusRow(rows.indexOf(next[0]));
      else submitButton.focus();
      rows.forEach((row, i) => row.classList.toggle("focused", i === focused && next.length > 0));
    } else if (event.key === "ArrowUp") {
      event.preventDefault();
      focusRow(focused - 1);
    } else if (event.key === "Tab") {
      event.preventDefault();
      focusRow(focused + (event.shiftKey ? -1 : 1));
    } else if (event.key === "Enter") {
      event.preventDefault();
      submit();
    } else if (event.key === "r" || event.key === "R") {
      event.preventDefault();
      replay();
    } else if (event.key === "?") {
      event.preventDefault();
      toggleHelp(true);
    } else if (event.key === "Escape") {
      toggleHelp(false);
    }
  }, true);
})();
