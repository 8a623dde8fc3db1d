// The participant's page of the browser coach (mjxcoach.teach.coach.server).
// Table frame: x along the table (the participant's end at -length/2, the robot's at +length/2),
// y across it. The screen shows the participant's end at the bottom: right = -y, down = -x.
"use strict";

const secret = location.pathname.split("/").pop();
const canvas = document.getElementById("table");
const ctx = canvas.getContext("2d");
const panel = document.getElementById("panel");
const progress = document.getElementById("progress");
const message = document.getElementById("message");

let ws = null, table = null, status = null, frame = null, seq = 0, result = null;
let scale = 1, cx = 0, cy = 0;
// what a test or a benchmark reads: frames drawn, their times, pointer-to-screen latencies
// (cursorLatencies: pointer event to the next drawn frame, what a locally drawn cursor gets)
// robot: where the robot's mallet and arm were last drawn (table metres)
const stats = window.coachStats = { draws: 0, drawTimes: [], latencies: [], lastEcho: null,
                                    cursorLatencies: [], frames: 0, results: [], errors: [],
                                    robot: null };
let pointerAt = null;
window.coachState = () => ({ status, frame, table, result });

function layout() {
  if (!table) return;
  const w = window.innerWidth, h = window.innerHeight - 40;
  const margin = 0.25;  // m around the table: the robot's base and the participant's hand
  scale = Math.min(w / (table.width + margin), h / (table.length + 2 * margin));
  canvas.width = Math.round((table.width + margin) * scale);
  canvas.height = Math.round((table.length + 2 * margin) * scale);
  cx = canvas.width / 2; cy = canvas.height / 2;
}
window.addEventListener("resize", layout);
const sx = (x, y) => cx - y * scale;   // screen from table
const sy = (x, y) => cy - x * scale;
window.coachToScreen = (x, y) => {     // page coordinates of a table point (tests use it)
  const r = canvas.getBoundingClientRect();
  return [r.left + sx(x, y) * r.width / canvas.width, r.top + sy(x, y) * r.height / canvas.height];
};

function send(msg) { if (ws && ws.readyState === 1) ws.send(JSON.stringify(msg)); }

canvas.addEventListener("pointermove", (e) => {
  if (!table) return;
  const r = canvas.getBoundingClientRect();
  const u = (e.clientX - r.left) * canvas.width / r.width;
  const v = (e.clientY - r.top) * canvas.height / r.height;
  const x = -(v - cy) / scale, y = -(u - cx) / scale;
  seq += 1;
  pointerAt = performance.now();
  send({ type: "pointer", x, y, t: pointerAt, seq });
});
canvas.addEventListener("pointerdown", (e) => canvas.setPointerCapture(e.pointerId));

function connect() {
  const proto = location.protocol === "https:" ? "wss" : "ws";
  ws = new WebSocket(`${proto}://${location.host}/ws/${secret}`);
  ws.onopen = () => { seq = 0; message.textContent = ""; };
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "frame") {
      frame = msg; stats.frames += 1;
    } else if (msg.type === "status") {
      if (msg.phase === "playing" && (!status || status.phase !== "playing")) {
        frame = null;
      }
      status = msg; table = msg.table; layout(); show();
    } else if (msg.type === "result") {
      result = msg; stats.results.push(msg);
      message.textContent = msg.goal ? "Goal!" : (msg.hit ? "Hit, but no goal" : "Missed");
    } else if (msg.type === "error") {
      stats.errors.push(msg.message); message.textContent = msg.message; note(msg.message);
    }
  };
  ws.onclose = (ev) => {
    if (ev.code === 4000) { message.textContent = "this session was opened in another window"; return; }
    message.textContent = "connection lost; reconnecting…";
    setTimeout(connect, 1000);
  };
}

// --- panels -----------------------------------------------------------------------------------
// Every form's wording comes from the server (status messages), so the page, the checks and
// the export name each question the same way.
const esc = (t) => String(t).replace(/[&<>"']/g, (c) => ({ "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" })[c]);
let lastPointerType = null;
window.addEventListener("pointermove", (e) => { lastPointerType = e.pointerType || lastPointerType; }, true);
window.addEventListener("pointerdown", (e) => { lastPointerType = e.pointerType || lastPointerType; }, true);

function note(text) { const el = document.getElementById("note"); if (el) el.textContent = text; }

function radios(name, choices) {
  return `<div class="scale">${choices.map((c) => `<label><input type="radio" name="${esc(name)}" value="${esc(c)}">${esc(c)}</label>`).join("")}</div>`;
}

function consentPanel(s) {
  panel.innerHTML = `<h2>Consent</h2>${s.consent.map((p, i) => (i === 0 ? `<p><b>${esc(p)}</b></p>` : `<p>${esc(p)}</p>`)).join("")}
    <label><input type="checkbox" id="agree"> I have read the above and agree to take part.</label>
    <button id="consent">Continue</button><p id="note" class="note"></p>`;
  document.getElementById("consent").onclick = () => {
    if (!document.getElementById("agree").checked) { note("To take part, tick the box to agree."); return; }
    send({ type: "consent", agree: true });
  };
}

function demographicsPanel(s) {
  let html = "<h2>About you</h2><form id='demographics'>";
  for (const q of s.demographics) {
    html += `<div class="item"><div>${esc(q.text)}</div>`;
    html += q.kind === "number"
      ? `<input type="number" name="${esc(q.key)}" min="${q.lo}" max="${q.hi}" step="1">`
      : radios(q.key, q.choices);
    html += "</div>";
  }
  panel.innerHTML = html + "<button type='submit'>Continue</button><p id='note' class='note'></p></form>";
  document.getElementById("demographics").addEventListener("submit", (e) => {
    e.preventDefault();
    const form = new FormData(e.target), answers = {}, missing = [];
    for (const q of s.demographics) {
      const v = form.get(q.key);
      if (v === null || v === "") { missing.push(q.text); continue; }
      answers[q.key] = q.kind === "number" ? Number(v) : v;
    }
    if (missing.length) { note(`Please answer: ${missing.join(" / ")}`); return; }
    send({ type: "demographics", answers });
  });
}

function instructionsPanel(s) {
  let html = document.getElementById("instructions").innerHTML;
  if (s.comprehension.length) {
    html += "<form id='comprehension'><h3>Before you start</h3>";
    for (const q of s.comprehension) html += `<div class="item"><div>${esc(q.text)}</div>${radios(q.key, q.choices)}</div>`;
    html += "</form>";
  }
  panel.innerHTML = html + "<button id='start'>Start</button><p id='note' class='note'></p>";
  document.getElementById("start").onclick = () => {
    const msg = { type: "start" };
    if (s.comprehension.length) {
      const form = new FormData(document.getElementById("comprehension")), answers = {};
      const missing = s.comprehension.filter((q) => !form.has(q.key));
      if (missing.length) { note(`Please answer: ${missing.map((q) => q.text).join(" / ")}`); return; }
      for (const q of s.comprehension) answers[q.key] = form.get(q.key);
      msg.comprehension = answers;
    }
    send(msg);
  };
}

function measureRefresh(ms) {  // frames per second the display shows (median frame interval)
  return new Promise((resolve) => {
    const times = [];
    const tick = (t) => {
      times.push(t);
      if (t - times[0] < ms) { requestAnimationFrame(tick); return; }
      const gaps = times.slice(1).map((v, i) => v - times[i]).sort((a, b) => a - b);
      resolve(gaps.length ? 1000 / gaps[Math.floor(gaps.length / 2)] : 0);
    };
    requestAnimationFrame(tick);
  });
}

function pointerType() {
  if (lastPointerType) return lastPointerType;
  if (matchMedia("(pointer: fine)").matches) return "mouse";
  if (matchMedia("(pointer: coarse)").matches) return "touch";
  return "unknown";
}

function devicePanel(s) {
  panel.innerHTML = `<h2>Checking your device</h2><p>The study measures how smoothly your screen
    shows the game and which pointer you use. Move your ${esc(s.device.pointer_types.join(" or "))} over this box,
    then press Check.</p><button id="check">Check</button><p id="note" class="note"></p>`;
  document.getElementById("check").onclick = async () => {
    if (s.fullscreen && document.documentElement.requestFullscreen && !document.fullscreenElement) {
      try { await document.documentElement.requestFullscreen(); } catch (err) { /* declined: recorded below */ }
    }
    note("measuring…");
    const hz = await measureRefresh(1000);
    send({ type: "device", refresh_hz: Math.round(hz * 10) / 10, pointer: pointerType(),
           screen_width: window.innerWidth, screen_height: window.innerHeight,
           fullscreen: !!document.fullscreenElement });
  };
}

function tlxItem(q) {
  return `<div class="item"><label for="${esc(q.key)}">${esc(q.text)}</label>
    <div class="tlx"><span>${esc(q.anchors[0])}</span><input type="range" class="unset" id="${esc(q.key)}" name="${esc(q.key)}" min="${q.lo}" max="${q.hi}" step="${q.step}" value="${(q.lo + q.hi) / 2}"><span>${esc(q.anchors[1])}</span>
    <output id="${esc(q.key)}_value">not answered</output></div></div>`;
}

function likertItem(q) {
  let html = `<div class="item">${esc(q.text)}<div class="scale">`;
  for (let v = q.lo; v <= q.hi; v++) html += `<label><input type="radio" name="${esc(q.key)}" value="${v}">${v}</label>`;
  if (q.does_not_fit) html += `<label><input type="radio" name="${esc(q.key)}" value="does_not_fit">does not fit</label>`;
  return html + "</div></div>";
}

function questionnaire(s) {
  let html = "<h2>Questionnaires</h2><form id='answers'>";
  for (const section of s.questionnaire) {
    html += `<fieldset><legend>${esc(section.title)}</legend>`;
    for (const q of section.items) {
      if (q.kind === "tlx") html += tlxItem(q);
      else if (q.kind === "likert") html += likertItem(q);
      else html += `<div class="item"><label for="${esc(q.key)}">${esc(q.text)}</label><textarea id="${esc(q.key)}" name="${esc(q.key)}" maxlength="${q.max_chars}" rows="3"></textarea></div>`;
    }
    html += "</fieldset>";
  }
  panel.innerHTML = html + "<button type='submit'>Submit</button><p id='missing' class='note'></p></form>";
  const items = s.questionnaire.flatMap((section) => section.items);
  for (const q of items.filter((i) => i.kind === "tlx")) {
    const input = document.getElementById(q.key);
    input.addEventListener("input", () => {  // answered once moved; the value is shown
      input.classList.remove("unset"); input.dataset.answered = "1";
      document.getElementById(`${q.key}_value`).textContent = input.value;
    });
  }
  document.getElementById("answers").addEventListener("submit", (e) => {
    e.preventDefault();
    const form = new FormData(e.target), answers = {}, missing = [];
    for (const q of items) {
      if (q.kind === "tlx") {
        const input = document.getElementById(q.key);
        answers[q.key] = input.dataset.answered ? Number(input.value) : null;
      } else if (q.kind === "likert") {
        const v = form.get(q.key);
        answers[q.key] = v === null ? null : (v === "does_not_fit" ? v : Number(v));
      } else answers[q.key] = form.get(q.key) || "";
      if (answers[q.key] === null) missing.push(q.name);
    }
    if (missing.length) { document.getElementById("missing").textContent = `Please answer: ${missing.join("; ")}`; return; }
    send({ type: "answers", answers });
  });
}

function donePanel(s) {
  const c = s.completion || {};
  panel.innerHTML = `<h2>Thank you!</h2><p>The session is over.</p>` +
    (c.code ? `<p>Your completion code: <b id="completion-code">${esc(c.code)}</b></p>` : "") +
    (c.url ? `<p><a id="completion-link" href="${esc(c.url)}">Return to the study's site</a> (you are taken there in a few seconds).</p>` : "");
  if (c.url) setTimeout(() => { location.href = c.url; }, 5000);
  if (document.fullscreenElement && document.exitFullscreen) document.exitFullscreen().catch(() => {});
}

// what the page measured in the round in flight, sent to be stored with the round
let roundAt = null;
function roundStats() {
  if (!roundAt || !status || status.phase !== "playing") return;
  const seconds = (performance.now() - roundAt.t) / 1000;
  const lat = stats.latencies.slice(Math.min(roundAt.latencies, stats.latencies.length)).sort((a, b) => a - b);
  if (seconds < 0.2 || stats.draws === roundAt.draws) return;
  send({ type: "stats", round: status.lesson.round, fps: Math.round(10 * (stats.draws - roundAt.draws) / seconds) / 10,
         latency_ms: lat.length ? Math.round(10 * lat[Math.floor(lat.length / 2)]) / 10 : null });
}
setInterval(roundStats, 250);

// focus and fullscreen losses, stored with the round they happen in
const focusEvent = (event) => send({ type: "focus", event });
window.addEventListener("blur", () => focusEvent("blur"));
window.addEventListener("focus", () => focusEvent("focus"));
document.addEventListener("visibilitychange", () => focusEvent(document.hidden ? "hidden" : "visible"));
document.addEventListener("fullscreenchange", () => focusEvent(document.fullscreenElement ? "fullscreen_enter" : "fullscreen_exit"));

let shownPhase = null;
function show() {
  const s = status;
  progress.textContent = `${s.participant} · round ${Math.min(s.played + 1, s.num_rounds)} of ${s.num_rounds}` + (s.stage ? ` · ${s.stage}` : "");
  const key = s.phase + (s.lesson ? s.lesson.round : "");
  if (s.phase === "playing" && shownPhase !== key) roundAt = { t: performance.now(), draws: stats.draws, latencies: stats.latencies.length };
  if (key === shownPhase && s.phase !== "rest") return;
  shownPhase = key;
  panel.hidden = false; panel.className = "panel";
  if (s.phase === "consent") {
    consentPanel(s);
  } else if (s.phase === "demographics") {
    demographicsPanel(s);
  } else if (s.phase === "instructions") {
    instructionsPanel(s);
  } else if (s.phase === "device") {
    devicePanel(s);
  } else if (s.phase === "rest") {
    let left = s.rest_s;
    panel.innerHTML = `<h2>Rest</h2><p>The next round starts in <b id="left">${Math.ceil(left)}</b> s.</p>`;
    clearInterval(window.restTimer);
    window.restTimer = setInterval(() => {
      left -= 1; const el = document.getElementById("left");
      if (el) el.textContent = Math.max(0, Math.ceil(left));
    }, 1000);
  } else if (s.phase === "lesson") {
    const l = s.lesson;
    frame = null;  // the puck waits at the serve spot
    panel.className = "panel small";
    panel.innerHTML = `<p>Round ${l.round} (${l.stage})${l.instruction ? ": the coach shows how to hit this serve" : ""}.</p><button id="ready">Serve</button>`;
    document.getElementById("ready").onclick = () => {
      result = null; message.textContent = "";
      if (s.fullscreen && document.documentElement.requestFullscreen && !document.fullscreenElement)
        document.documentElement.requestFullscreen().catch(() => {});
      send({ type: "ready", round: l.round });
    };
  } else if (s.phase === "playing") {
    panel.hidden = true;
  } else if (s.phase === "questionnaire") {
    questionnaire(s);
  } else if (s.phase === "done") {
    donePanel(s);
  } else if (s.phase === "paused") {
    panel.innerHTML = "<h2>Paused</h2><p>The experimenter has paused the session.</p>";
  } else if (s.phase === "aborted") {
    panel.innerHTML = "<h2>Session ended</h2><p>The experimenter has ended the session.</p>";
  }
}

// --- drawing ----------------------------------------------------------------------------------
function disk(x, y, r, fill) {
  ctx.beginPath(); ctx.arc(sx(x, y), sy(x, y), r * scale, 0, 2 * Math.PI);
  ctx.fillStyle = fill; ctx.fill();
}
function arrow(x, y, vx, vy, color, k = 0.25) {
  const x1 = x + vx * k, y1 = y + vy * k;
  ctx.strokeStyle = ctx.fillStyle = color; ctx.lineWidth = 4;
  ctx.beginPath(); ctx.moveTo(sx(x, y), sy(x, y)); ctx.lineTo(sx(x1, y1), sy(x1, y1)); ctx.stroke();
  const a = Math.atan2(sy(x1, y1) - sy(x, y), sx(x1, y1) - sx(x, y));
  ctx.beginPath(); ctx.moveTo(sx(x1, y1), sy(x1, y1));
  ctx.lineTo(sx(x1, y1) - 14 * Math.cos(a - 0.4), sy(x1, y1) - 14 * Math.sin(a - 0.4));
  ctx.lineTo(sx(x1, y1) - 14 * Math.cos(a + 0.4), sy(x1, y1) - 14 * Math.sin(a + 0.4));
  ctx.fill();
}

function robotMallet() {
  // the robot's mallet where the simulation has it (the latest frame, else the table's place
  // for it); null where the table has none
  return frame && frame.coach ? frame.coach : table.coach_mallet;
}

function draw(now) {
  requestAnimationFrame(draw);
  if (!table) return;
  const L = table.length, W = table.width;
  ctx.fillStyle = "#1d2430"; ctx.fillRect(0, 0, canvas.width, canvas.height);
  ctx.fillStyle = "#dfe8f2";
  ctx.fillRect(sx(0, W / 2), sy(L / 2, 0), W * scale, L * scale);
  ctx.strokeStyle = "#9ab"; ctx.lineWidth = 2;
  ctx.beginPath(); ctx.moveTo(sx(0, W / 2), sy(0, 0)); ctx.lineTo(sx(0, -W / 2), sy(0, 0)); ctx.stroke();
  const [gx, gy] = table.goal_center, [gw, gh] = table.goal_size;
  ctx.strokeStyle = "#1a9a3a"; ctx.lineWidth = 4;
  ctx.strokeRect(sx(0, gy + gh / 2), sy(gx + gw / 2, 0), gh * scale, gw * scale);
  const l = status && status.lesson;
  if (l && l.instruction && (status.phase === "lesson" || status.phase === "playing")) {
    arrow(table.serve_x, 0, l.serve[0], l.serve[1], "#1f5fd1");
    const s = l.hitting_state;
    if (l.path) {
      ctx.setLineDash([10, 8]); ctx.strokeStyle = "#d12f2f"; ctx.lineWidth = 2; ctx.beginPath();
      l.path.forEach(([x, y], i) => (i ? ctx.lineTo(sx(x, y), sy(x, y)) : ctx.moveTo(sx(x, y), sy(x, y))));
      ctx.stroke(); ctx.setLineDash([]);
    }
    arrow(s[0], s[1], s[2], s[3], "#d12f2f", 0.15);
  }
  // the robot: its base beyond the far end, its arm straight along the table to its mallet
  // (the sim keeps both clear of the goal: sim.coach)
  const robot = robotMallet(), bx = L / 2 + 0.18;
  if (robot) {
    const [rx, ry] = robot;
    ctx.strokeStyle = "#555c66"; ctx.lineWidth = 10; ctx.lineCap = "round";
    ctx.beginPath(); ctx.moveTo(sx(bx, ry), sy(bx, ry)); ctx.lineTo(sx(rx, ry), sy(rx, ry));
    ctx.stroke();
    disk(bx, ry, 0.05, "#333a44");
    disk(rx, ry, table.mallet_radius, "#6c7480");
    stats.robot = { mallet: [rx, ry], arm: [[bx, ry], [rx, ry]] };
  } else {
    disk(bx, 0, 0.05, "#333a44");
    stats.robot = { mallet: null, arm: [] };
  }
  const puck = frame ? frame.puck : [table.serve_x, 0];
  const hand = frame ? frame.hand : [table.hand_x, 0];
  disk(puck[0], puck[1], table.puck_radius, "#16181c");  // black: apart from the red arrow
  disk(hand[0], hand[1], table.mallet_radius, "#2a66d9");
  stats.draws += 1; stats.drawTimes.push(now);
  if (stats.drawTimes.length > 600) stats.drawTimes.shift();
  const drawn = performance.now();  // (the animation frame's own time stamp can precede events)
  if (pointerAt !== null) {
    stats.cursorLatencies.push(drawn - pointerAt); pointerAt = null;
    if (stats.cursorLatencies.length > 2000) stats.cursorLatencies.shift();
  }
  if (frame && frame.echo !== null && frame.echo !== stats.lastEcho) {
    stats.lastEcho = frame.echo; stats.latencies.push(drawn - frame.echo);
    if (stats.latencies.length > 2000) stats.latencies.shift();
  }
}

connect();
requestAnimationFrame(draw);
