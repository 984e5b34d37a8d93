// The question page: rank three videos 0, 1, 2 or None, by mouse or keyboard.
(function () {
  "use strict";
  const root = document.getElementById("questionnaire");
  if (!root) return;
  const question = Number(root.dataset.question);
  const answerUrl = root.dataset.answerUrl;
  const form = document.getElementById("ranks");
  const clips = Array.from(form.querySelectorAll(".clip"));
  const videos = Array.from(root.querySelectorAll("video"));
  const submitButton = document.getElementById("submit");
  const errorBox = document.getElementById("answer-error");
  const help = document.getElementById("help");
  const csrf = document.querySelector("input[name=csrfmiddlewaretoken]").value;
  const RANK_KEYS = { "0": "0", "1": "1", "2": "2", n: "none", N: "none" };
  let focused = 0;
  let sending = false;

  // --- time on task: only while the page is visible, across reloads -------
  timeOnTask.track("question-time-" + question);

  // --- videos ----------------------------------------------------------------
  function replay() {
    videos.forEach(function (video) {
      video.currentTime = 0;
      video.play().catch(function () {});
    });
  }
  document.getElementById("replay").addEventListener("click", replay);
  videos.forEach((video) => video.play().catch(function () {}));

  // --- choices and the once-each rule ------------------------------------------
  function letter(clip) { return clip.dataset.letter; }
  function chosen(clip) {
    const input = clip.querySelector("input:checked");
    return input ? input.value : null;
  }
  function showError(message) {
    errorBox.textContent = message;
    errorBox.hidden = false;
  }
  function clearError() {
    errorBox.hidden = true;
    errorBox.textContent = "";
  }
  // The rule the server also enforces: 0, 1 and 2 once each, None any number.
  function clashes() {
    const byRank = {};
    clips.forEach(function (clip) {
      const value = chosen(clip);
      if (value !== null && value !== "none") (byRank[value] = byRank[value] || []).push(clip);
    });
    return Object.keys(byRank).sort().filter((rank) => byRank[rank].length > 1)
      .map((rank) => ({ rank: rank, clips: byRank[rank] }));
  }
  function clashMessage(found) {
    return found.map((c) => c.rank + " is chosen for videos " + c.clips.map(letter).join(" and "))
      .join("; ") + ". Each of 0, 1 and 2 can be used for one video only (None as often as you like): change one of them.";
  }
  function check() {
    const found = clashes();
    clips.forEach((clip) => clip.classList.remove("clash"));
    found.forEach((c) => c.clips.forEach((clip) => clip.classList.add("clash")));
    if (found.length) showError(clashMessage(found));
    else clearError();
    return found;
  }
  function focusClip(index) {
    focused = (index + clips.length) % clips.length;
    clips.forEach((clip, i) => clip.classList.toggle("focused", i === focused));
    clips[focused].focus({ preventScroll: true });
  }
  function choose(clip, value) {
    clip.querySelector('input[value="' + value + '"]').checked = true;
    clip.classList.add("answered");
    check();
  }
  clips.forEach(function (clip, i) {
    clip.addEventListener("click", function () { focusClip(i); });
    clip.querySelectorAll("input").forEach(function (input) {
      input.addEventListener("change", function () {
        clip.classList.add("answered");
        check();
      });
    });
  });
  focusClip(0);

  // --- submit ----------------------------------------------------------------
  function finish(url) {
    timeOnTask.forget();
    window.location.assign(url);
  }

  async function submit() {
    if (sending) return;
    const found = check();
    if (found.length) {
      showError("Not sent: " + clashMessage(found));
      return;
    }
    const missing = clips.filter((clip) => chosen(clip) === null);
    if (missing.length) {
      showError("Choose 0, 1, 2 or None for video " + missing.map(letter).join(", ") + ".");
      focusClip(clips.indexOf(missing[0]));
      return;
    }
    const answer = clips.map(function (clip) {
      const value = chosen(clip);
      return value === "none" ? null : Number(value);
    });
    sending = true;
    submitButton.disabled = true;
    submitButton.textContent = "Saving …";
    clearError();
    const result = await postAnswer(answerUrl, {
      question: question, answer: answer, time_on_task_ms: timeOnTask.ms(),
    }, csrf);
    const body = result === null ? {} : result.body;
    if (result === null) {
      showError("Could not reach the server; your answer is not saved yet. Try again.");
    } else if (result.response.ok && body.stored) {
      return finish(body.next_url);
    } else if (result.response.status === 409 && body.already_stored) {
      // An earlier try of this very answer got through: go on.
      return finish(body.next_url);
    } else if (result.response.status === 409 && body.next_url) {
      showError(body.error);
      window.setTimeout(() => window.location.assign(body.next_url), 1500);
      return;
    } else {
      showError(body.error || "The server refused the answer (" + result.response.status + ").");
    }
    sending = false;
    submitButton.disabled = false;
    submitButton.textContent = "Submit (Enter)";
  }

  // --- keyboard --------------------------------------------------------------
  pageControls({ form, help, submit, replay, keys(event) {
    if (event.key in RANK_KEYS) {
      event.preventDefault();
      choose(clips[focused], RANK_KEYS[event.key]);
      const next = clips.findIndex((clip) => chosen(clip) === null);
      if (next >= 0 && !clashes().length) focusClip(next);
    } else if (event.key === "ArrowRight" || (event.key === "Tab" && !event.shiftKey)) {
      event.preventDefault();
      focusClip(focused + 1);
    } else if (event.key === "ArrowLeft" || (event.key === "Tab" && event.shiftKey)) {
      event.preventDefault();
      focusClip(focused - 1);
    } else {
      return false;
    }
    return true;
  } });
})();

