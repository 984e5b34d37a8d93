// The playground: start a live planner run, steer it with sliders or an
// instruction, and show its latest frame and a target-vs-actual chart.
(function () {
  "use strict";
  const root = document.getElementById("playground");
  const startButton = document.getElementById("pg-start");
  if (!root || !startButton) return;
  const csrf = document.querySelector("input[name=csrfmiddlewaretoken]").value;
  const frame = document.getElementById("pg-frame");
  const status = document.getElementById("pg-status");
  const clock = document.getElementById("pg-clock");
  const speed = document.getElementById("pg-speed");
  const stopButton = document.getElementById("pg-stop");
  const instructButton = document.getElementById("pg-instruct");
  const instruction = document.getElementById("pg-instruction");
  const answer = document.getElementById("pg-answer");
  const chart = document.getElementById("pg-chart");
  const rows = Array.from(document.querySelectorAll(".pg-attribute"));
  let urls = null;
  let timer = null;
  let lastStep = -1;

  function post(url, body) {
    return fetch(url, {
      method: "POST",
      credentials: "same-origin",
      headers: { "Content-Type": "application/json", "X-CSRFToken": csrf },
      body: JSON.stringify(body || {}),
    }).then(async (response) => {
      const data = await response.json().catch(() => ({}));
      if (!response.ok) throw new Error(data.error || response.statusText);
      return data;
    });
  }

  function preference() {
    const target = {};
    const mask = [];
    rows.forEach((row) => {
      const name = row.dataset.attribute;
      target[name] = parseFloat(row.querySelector(".pg-value").value);
      if (row.querySelector(".pg-use").checked) mask.push(name);
    });
    return { target, mask };
  }

  function showPreference(target, mask) {
    rows.forEach((row) => {
      const name = row.dataset.attribute;
      if (name in target) {
        row.querySelector(".pg-value").value = target[name];
        row.querySelector(".pg-shown").textContent = Number(target[name]).toFixed(2);
      }
      row.querySelector(".pg-use").checked = mask.includes(name);
    });
  }

  function sendPreference() {
    rows.forEach((row) => {
      row.querySelector(".pg-shown").textContent =
        Number(row.querySelector(".pg-value").value).toFixed(2);
    });
    if (!urls) return;
    const { target, mask } = preference();
    post(urls.target, { target, mask }).catch((error) => {
      answer.textContent = error.message;
    });
  }

  function drawChart(history) {
    const context = chart.getContext("2d");
    context.clearRect(0, 0, chart.width, chart.height);
    if (!history || history.length < 2) return;
    const values = history.map((h) => h.physical.speed).filter((v) => v !== undefined);
    if (!values.length) return;
    const top = Math.max(3, ...values);
    context.strokeStyle = "#c0392b";
    context.beginPath();
    history.forEach((h, i) => {
      const x = (i / (history.length - 1)) * chart.width;
      const y = chart.height - ((h.physical.speed || 0) / top) * chart.height;
      if (i === 0) context.moveTo(x, y);
      else context.lineTo(x, y);
    });
    context.stroke();
    context.fillStyle = "#555";
    context.fillText("speed (m/s) over the last " + history.length + " frames", 4, 12);
  }

  // What the robot does now (the physics scripts over the last plan horizon).
  const UNITS = { speed: "m/s", torso_height: "m", stride: "m", jump_height: "m", head_height: "m" };
  function showPhysical(physical) {
    const box = document.getElementById("pg-physical");
    if (!box) return;
    box.replaceChildren();
    for (const [name, value] of Object.entries(physical)) {
      const item = document.createElement("span");
      item.dataset.physical = name;
      item.dataset.value = value;
      item.textContent = `${name.replace("_", " ")} ${Number(value).toFixed(2)}${UNITS[name] ? " " + UNITS[name] : ""}`;
      box.append(item, " ");
    }
  }

  function poll() {
    if (!urls) return;
    fetch(urls.state, { credentials: "same-origin" })
      .then((response) => response.json())
      .then((state) => {
        status.textContent = state.status + (state.error ? " (" + state.error + ")" : "");
        if (state.step !== undefined && state.step !== lastStep) {
          lastStep = state.step;
          frame.src = urls.frame + "?step=" + state.step;
          clock.textContent = state.seconds + " s";
          speed.textContent = state.decisions_per_second + " decisions/s";
          showPhysical(state.physical || {});
          drawChart(state.history);
        }
        if (state.status === "stopped" || state.status === "failed") {
          finish();
        }
      })
      .catch(() => {});
  }

  function finish() {
    clearInterval(timer);
    timer = null;
    startButton.disabled = false;
    stopButton.disabled = true;
    instructButton.disabled = true;
  }

  startButton.addEventListener("click", () => {
    startButton.disabled = true;
    const { target, mask } = preference();
    const planner = parseInt(document.getElementById("pg-planner").value, 10);
    post(root.dataset.startUrl, { planner, target, mask })
      .then((data) => {
        urls = data;
        lastStep = -1;
        status.textContent = "starting";
        stopButton.disabled = false;
        instructButton.disabled = false;
        timer = setInterval(poll, 150);
      })
      .catch((error) => {
        answer.textContent = error.message;
        startButton.disabled = false;
      });
  });

  stopButton.addEventListener("click", () => {
    if (urls) post(urls.stop).catch(() => {});
  });

  rows.forEach((row) => {
    row.querySelector(".pg-value").addEventListener("input", sendPreference);
    row.querySelector(".pg-use").addEventListener("change", sendPreference);
  });

  document.getElementById("pg-instruct-form").addEventListener("submit", (event) => {
    event.preventDefault();
    if (!urls) return;
    post(urls.instruct, { text: instruction.value })
      .then((data) => {
        answer.textContent = data.understood
          ? data.message
          : data.message + (data.detail ? " " + data.detail : "");
        answer.dataset.understood = data.understood ? "yes" : "no";
        if (data.understood) showPreference(data.target, data.mask);
      })
      .catch((error) => {
        answer.textContent = error.message;
      });
  });

  window.addEventListener("beforeunload", () => {
    if (urls) navigator.sendBeacon && post(urls.stop).catch(() => {});
  });
})();
