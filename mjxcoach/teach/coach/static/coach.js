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
      stats.errors.push(msg.message); message.textContent = msg.message;
    }
  };
  ws.onclose = (ev) => {
    if (ev.code === 4000) { message.textContent = "this session was opened in another window"; return; }
    message.textContent = "connection lost; reconnecting…";
    setTimeout(connect, 1000);
  };
}

// --- panels -----------------------------------------------------------------------------------
const TLX = [["tlx_mental", "Mental demand: how mentally demanding was the task?"],
  ["tlx_physical", "Physical demand: how physically demanding was the task?"],
  ["tlx_temporal", "Temporal demand: how hurried or rushed was the pace of the task?"],
  ["tlx_performance", "Performance: how successful were you in accomplishing what you were asked to do? (0 perfect, 100 failure)"],
  ["tlx_effort", "Effort: how hard did you have to work to accomplish your level of performance?"],
  ["tlx_frustration", "Frustration: how insecure, discouraged, irritated, stressed and annoyed were you?"]];
const SUS = ["I think that I would like to use this system frequently.",
  "I found the system unnecessarily complex.", "I thought the system was easy to use.",
  "I think that I would need the support of a technical person to be able to use this system.",
  "I found the various functions in this system were well integrated.",
  "I thought there was too much inconsistency in this system.",
  "I would imagine that most people would learn to use this system very quickly.",
  "I found the system very cumbersome to use.", "I felt very confident using the system.",
  "I needed to learn a lot of things before I could get going with this system."];
const MDMT = [["mdmt_capable", "capable"], ["mdmt_skilled", "skilled"],
  ["mdmt_competent", "competent"], ["mdmt_meticulous", "meticulous"]];

function scaleItem(name, lo, hi) {
  let html = `<div class="scale">`;
  for (let v = lo; v <= hi; v++) html += `<label><input type="radio" name="${name}" value="${v}">${v}</label>`;
  return html + "</div>";
}

function questionnaire() {
  let html = "<h2>Questionnaires</h2><form id='answers'><fieldset><legend>NASA Task Load Index (0 = very low, 100 = very high)</legend>";
  for (const [name, text] of TLX)
    html += `<div class="item"><label for="${name}">${text}</label><input type="range" id="${name}" name="${name}" min="0" max="100" step="5" value="50"></div>`;
  html += "</fieldset><fieldset><legend>System Usability Scale (1 = strongly disagree, 5 = strongly agree)</legend>";
  SUS.forEach((text, i) => { html += `<div class="item">${i + 1}. ${text}${scaleItem(`sus_${i + 1}`, 1, 5)}</div>`; });
  html += "</fieldset><fieldset><legend>How well does each word describe the robot coach? (0 = not at all, 7 = very)</legend>";
  for (const [name, word] of MDMT) html += `<div class="item">${word}${scaleItem(name, 0, 7)}</div>`;
  html += "</fieldset><button type='submit'>Submit</button><p id='missing'></p></form>";
  panel.innerHTML = html;
  document.getElementById("answers").addEventListener("submit", (e) => {
    e.preventDefault();
    const form = new FormData(e.target), answers = {};
    const names = [...TLX.map((t) => t[0]), ...SUS.map((_, i) => `sus_${i + 1}`), ...MDMT.map((m) => m[0])];
    const missing = names.filter((n) => !form.has(n));
    if (missing.length) { document.getElementById("missing").textContent = `Please answer: ${missing.join(", ")}`; return; }
    for (const n of names) answers[n] = Number(form.get(n));
    send({ type: "answers", answers });
  });
}

let shownPhase = null;
function show() {
  const s = status;
  progress.textContent = `${s.participant} · round ${Math.min(s.played + 1, s.num_rounds)} of ${s.num_rounds}` + (s.stage ? ` · ${s.stage}` : "");
  const key = s.phase + (s.lesson ? s.lesson.round : "");
  if (key === shownPhase && s.phase !== "rest") return;
  shownPhase = key;
  panel.hidden = false; panel.className = "panel";
  if (s.phase === "instructions") {
    panel.innerHTML = document.getElementById("instructions").innerHTML;
    document.getElementById("start").onclick = () => send({ type: "start" });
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
    document.getElementById("ready").onclick = () => { result = null; message.textContent = ""; send({ type: "ready", round: l.round }); };
  } else if (s.phase === "playing") {
    panel.hidden = true;
  } else if (s.phase === "questionnaire") {
    questionnaire();
  } else if (s.phase === "done") {
    panel.innerHTML = "<h2>Thank you!</h2><p>The session is over.</p>";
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
  disk(puck[0], puck[1], table.puck_radius, "#d62020");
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
