// The annotate page: keyboard labelling, idempotent submit, time on task.
// A stored submit's answer carries the next pair, which is swapped in place.
(function () {
  "use strict";
  const root = document.getElementById("annotate");
  if (!root) return;
  let assignment = Number(root.dataset.assignment);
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

  // --- per assignment, kept across reloads: a submit token, time on task --
  function randomToken() {
    const bytes = new Uint8Array(16);
    window.crypto.getRandomValues(bytes);
    return Array.from(bytes, (b) => b.toString(16).padStart(2, "0")).join("");
  }
  let tokenKey, submitToken;
  function startAssignment() {
    tokenKey = "submit-token-" + assignment;
    submitToken = sessionStorage.getItem(tokenKey);
    if (!submitToken) {
      submitToken = randomToken();
      sessionStorage.setItem(tokenKey, submitToken);
    }
    // Time on task counts only while the page is visible.
    timeOnTask.track("time-on-task-" + assignment);
  }
  startAssignment();

  // --- video ---------------------------------------------------------------
  function replay() {
    video.currentTime = 0;
    video.play().catch(function () {});
  }
  document.getElementById("replay").addEventListener("click", replay);
  root.querySelectorAll(".speed button").forEach(function (button) {
    button.addEventListener("click", function () {
      // The default rate carries over to the next pair's video.
      video.defaultPlaybackRate = video.playbackRate = Number(button.dataset.rate);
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

  // --- submit --------------------------------------------------------------
  function showError(message) {
    errorBox.textContent = message;
    errorBox.hidden = false;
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
    const result = await postAnswer(submitUrl, {
      assignment: assignment,
      labels: labels,
      submit_token: submitToken,
      time_on_task_ms: timeOnTask.ms(),
    }, csrf);
    if (result === null) {
      showError("Could not reach the server; your labels are not saved yet. Try again.");
    } else if (result.response.ok && result.body.stored) {
      sessionStorage.removeItem(tokenKey);
      timeOnTask.forget();
      if (!showNext(result.body.next)) window.location.assign(result.body.next_url);
      return;
    } else if (result.response.status === 409 && result.body.next_url) {
      showError(result.body.error);
      window.setTimeout(() => window.location.assign(result.body.next_url), 1500);
      return;
    } else {
      showError(result.body.error || "The server refused the labels (" + result.response.status + ").");
    }
    sending = false;
    submitButton.disabled = false;
    submitButton.textContent = "Submit (Enter)";
  }

  // The next pair, in place of the one just stored; false when the page has
  // to load instead (finished, no pair open right now, other attributes).
  function showNext(next) {
    const a = next && next.assignment;
    if (!a) return false;
    const names = a.attributes.map((x) => x.name).join(",");
    if (names !== rows.map((row) => row.dataset.attribute).join(",")) return false;
    assignment = a.id;
    root.dataset.assignment = String(a.id);
    startAssignment();
    video.src = a.video_url;
    video.play().catch(function () {});
    rows.forEach(function (row) {
      row.querySelectorAll("input").forEach((input) => { input.checked = false; });
      row.classList.remove("answered");
    });
    document.getElementById("progress-n").textContent = String(next.done + 1);
    document.getElementById("quota-progress").value = next.done;
    sending = false;
    submitButton.disabled = false;
    submitButton.textContent = "Submit (Enter)";
    focusRow(0);
    return true;
  }

  // --- keyboard ------------------------------------------------------------
  pageControls({ form, help, submit, replay, keys(event) {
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
    } else {
      return false;
    }
    return true;
  } });
})();

