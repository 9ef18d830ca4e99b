# ruff: noqa: E501 - the page is HTML and JavaScript, kept readable as it is
"""The page ``GET /`` serves: take or pick a photo, see where you are on the map's top view;
or "Follow me": the camera's stream tracked through a session, the trail on the top view.

Self-contained (no external assets) and served with a strict Content-Security-Policy: its
one script and one style sheet carry the response's nonce (``{nonce}``), nothing inline runs
otherwise. Everything the server sends is shown with ``textContent`` or drawn on the canvas,
never inserted as HTML; the only server-side value, the title, is escaped by the caller. With
API keys the page asks for the key once and keeps it in ``sessionStorage`` (never in the URL,
where it would land in history and logs), and sends it as ``X-API-Key`` with every request,
thumbnails included (fetched, then shown from a blob URL). ``window.visloc`` keeps what was
drawn (canvas pixels), so a browser test can check the drawing.
"""

PAGE = """<!doctype html>
<html lang="en"><head><meta charset="utf-8">
<meta name="viewport" content="width=device-width, initial-scale=1">
<title>{title}</title>
<style nonce="{nonce}">
body{font-family:system-ui,sans-serif;max-width:48rem;margin:1rem auto;padding:0 1rem;color:#222}
h1{font-size:1.4rem;margin:.2rem 0}
#status{font-size:1.2rem;font-weight:600;margin:.6rem 0}
#status.localized{color:#1a7f37}#status.ambiguous{color:#9a6700}
#status.not_found,#status.insufficient_features,#status.error{color:#cf222e}
canvas{width:100%;border:1px solid #ccc;border-radius:6px;background:#fafafa;touch-action:none}
.row{display:flex;gap:1rem;flex-wrap:wrap;align-items:flex-start;margin-top:.6rem}
#view{max-width:240px;border-radius:6px}
#camera{max-width:240px;border-radius:6px;display:block;margin:.4rem 0}
table{border-collapse:collapse;font-size:.9rem}td{padding:.1rem .6rem;border-bottom:1px solid #eee}
button,input{font-size:1rem}
figure{margin:0}[hidden]{display:none!important}
</style></head>
<body>
<h1 id="title">visloc: where am I?</h1>
<p id="summary">Loading the map...</p>
<form id="keyform" hidden><label>API key <input id="key" type="password" autocomplete="off"
required></label> <button id="usekey">Use key</button></form>
<form id="form"><input id="file" type="file" name="image" accept="image/*" capture="environment"
required> <button id="go">Locate</button></form>
<p><button id="follow" type="button">Follow me</button> <span id="following"></span></p>
<video id="camera" playsinline muted hidden></video>
<div id="status" role="status"></div>
<canvas id="map" width="900" height="600" aria-label="top view of the map"></canvas>
<div class="row"><figure><img id="view" alt="the matched map view" hidden>
<figcaption id="viewname"></figcaption></figure>
<table id="timings" aria-label="stage timings"></table></div>
<script nonce="{nonce}">
"use strict";
const KEY_SLOT = "visloc-api-key";
const headers = () => { const key = sessionStorage.getItem(KEY_SLOT); return key ? {"X-API-Key": key} : {}; };
const canvas = document.getElementById("map"), ctx = canvas.getContext("2d");
const palette = ["#4e79a7","#f28e2b","#59a14f","#e15759","#76b7b2","#edc948","#b07aa1","#ff9da7","#9c755f","#bab0ac"];
window.visloc = {state: "loading", drawn: {}};
let map = null, frame = null;

function setText(id, text) { document.getElementById(id).textContent = text; }

function fit() {
  const xs = map.images.map(i => i.x).concat(map.places.map(p => p.x));
  const ys = map.images.map(i => i.y).concat(map.places.map(p => p.y));
  const minX = Math.min(...xs, 0), maxX = Math.max(...xs, 0);
  const minY = Math.min(...ys, 0), maxY = Math.max(...ys, 0);
  const margin = 40, w = canvas.width - 2 * margin, h = canvas.height - 2 * margin;
  const scale = Math.min(w / Math.max(maxX - minX, 1e-6), h / Math.max(maxY - minY, 1e-6));
  const cx = (minX + maxX) / 2, cy = (minY + maxY) / 2;
  return {scale, px: (x, y) => [canvas.width / 2 + (x - cx) * scale, canvas.height / 2 - (y - cy) * scale]};
}

function drawMap() {
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  frame = fit();
  ctx.lineWidth = 1;
  if (map.trajectory.length > 1) {
    ctx.strokeStyle = "#bbb"; ctx.beginPath();
    map.trajectory.forEach(([x, y], k) => { const [u, v] = frame.px(x, y); k ? ctx.lineTo(u, v) : ctx.moveTo(u, v); });
    ctx.stroke();
  } else {
    ctx.strokeStyle = "#ddd";
    for (const [a, b] of map.edges) {
      const [u1, v1] = frame.px(map.places[a].x, map.places[a].y), [u2, v2] = frame.px(map.places[b].x, map.places[b].y);
      ctx.beginPath(); ctx.moveTo(u1, v1); ctx.lineTo(u2, v2); ctx.stroke();
    }
  }
  for (const image of map.images) {
    const [u, v] = frame.px(image.x, image.y);
    ctx.fillStyle = palette[image.place % palette.length];
    ctx.beginPath(); ctx.arc(u, v, 3, 0, 2 * Math.PI); ctx.fill();
  }
  ctx.fillStyle = "#333"; ctx.font = "13px system-ui";
  const step = Math.max(1, Math.ceil(map.places.length / 30));
  map.places.forEach((p, k) => {
    if (k % step !== 0) return;
    const [u, v] = frame.px(p.x, p.y);
    ctx.fillText(p.name, Math.min(u + 5, canvas.width - ctx.measureText(p.name).width - 2), Math.max(v - 5, 12));
  });
}

function project(point) {
  const d = [0, 1, 2].map(k => point[k] - map.origin[k]);
  return map.axes.map(a => a[0] * d[0] + a[1] * d[1] + a[2] * d[2]);
}

function drawAnswer(answer) {
  drawMap();
  window.visloc.drawn = {};
  if (answer.view) {
    const image = map.images.find(i => i.id === answer.view.image_id);
    if (image) {
      const [u, v] = frame.px(image.x, image.y);
      ctx.strokeStyle = "#000"; ctx.lineWidth = 2;
      ctx.beginPath(); ctx.arc(u, v, 9, 0, 2 * Math.PI); ctx.stroke();
      window.visloc.drawn.view = [u, v];
    }
  }
  const pose = answer.camera_pose;
  if (pose && map.metric) {
    const [x, y] = project(pose.position);
    const [u, v] = frame.px(x, y);
    const forward = pose.camera_to_world.map(row => row[2]);
    const ahead = project(pose.position.map((p, k) => p + forward[k]));
    let du = ahead[0] - x, dv = -(ahead[1] - y);
    const norm = Math.hypot(du, dv) || 1; du /= norm; dv /= norm;
    ctx.fillStyle = "#d00"; ctx.strokeStyle = "#d00"; ctx.lineWidth = 3;
    ctx.beginPath(); ctx.arc(u, v, 7, 0, 2 * Math.PI); ctx.fill();
    ctx.beginPath(); ctx.moveTo(u, v); ctx.lineTo(u + 30 * du, v + 30 * dv); ctx.stroke();
    window.visloc.drawn.camera = [u, v];
    window.visloc.drawn.heading = [du, dv];
  }
}

// Places and scores as words, best first: "place-08 (64.7), place-09 (64.7) or place-05 (57.3)".
function rankedPlaces(places) {
  const ranked = [...(places || [])].sort((a, b) => b.score - a.score);
  const named = ranked.map(p => p.place + " (" + Number(p.score).toFixed(1) + ")");
  return named.length > 1 ? named.slice(0, -1).join(", ") + " or " + named[named.length - 1] : (named[0] || "");
}

function describe(answer) {
  if (answer.status === "localized") return "You are in " + answer.place + (answer.camera_pose ? "; the camera pose is estimated." : ".");
  if (answer.status === "ambiguous") return "Not sure where you are: perhaps " + rankedPlaces(answer.places) + ". Take another photo.";
  if (answer.status === "not_found") return "Not found in this map.";
  return answer.reason || answer.status;
}

function showTimings(timings) {
  const table = document.getElementById("timings");
  table.replaceChildren();
  for (const [stage, ms] of Object.entries(timings || {})) {
    const row = table.insertRow();
    row.insertCell().textContent = stage.replace(/_ms$/, "");
    row.insertCell().textContent = Number(ms).toFixed(1) + " ms";
  }
}

async function loadMap() {
  const response = await fetch("/map.json", {headers: headers()});
  if (response.status === 401) {
    setText("summary", "This service needs an API key.");
    document.getElementById("keyform").hidden = false;
    window.visloc.state = "key";
    return;
  }
  if (!response.ok) { setText("summary", "The map could not be loaded (" + response.status + ")."); return; }
  document.getElementById("keyform").hidden = true;
  map = await response.json();
  setText("title", "visloc: " + map.name);
  setText("summary", map.images.length + " views in " + map.places.length + " places" +
    (map.metric ? " (top view from the recorded poses)" : " (places laid out as a graph)") + ". Take or choose a photo.");
  drawMap();
  window.visloc.state = "ready";
}

async function showView(imageId) {
  const view = document.getElementById("view");
  if (view.src.startsWith("blob:")) URL.revokeObjectURL(view.src);
  const response = await fetch("/views/" + imageId, {headers: headers()});
  if (!response.ok) { view.hidden = true; return; }
  view.src = URL.createObjectURL(await response.blob());
  view.hidden = false;
}

document.getElementById("keyform").addEventListener("submit", (event) => {
  event.preventDefault();
  sessionStorage.setItem(KEY_SLOT, document.getElementById("key").value.trim());
  document.getElementById("key").value = "";
  loadMap();
});

document.getElementById("form").addEventListener("submit", async (event) => {
  event.preventDefault();
  const status = document.getElementById("status");
  status.className = ""; status.textContent = "Locating...";
  window.visloc.state = "locating";
  const body = new FormData();
  body.append("image", document.getElementById("file").files[0]);
  let answer;
  try {
    const response = await fetch("/locate", {method: "POST", body, headers: headers()});
    answer = await response.json();
    if (!response.ok) answer = {status: "error", reason: (answer.error || "error") + ": " + (answer.detail || response.status)};
  } catch (problem) {
    answer = {status: "error", reason: "the service did not answer: " + problem};
  }
  status.className = answer.status; status.textContent = describe(answer);
  if (answer.view) {
    await showView(answer.view.image_id);
    setText("viewname", viewCaption(answer));
  } else { document.getElementById("view").hidden = true; setText("viewname", ""); }
  showTimings(answer.timings);
  if (map) drawAnswer(answer);
  window.visloc.answer = answer;
  window.visloc.state = "answered";
});

// The answer's place is where the camera is; its matched view can sit across a place
// boundary (the pose or the verification chose a neighbour): then the caption says so, and why.
function viewCaption(answer) {
  const view = answer.view;
  const matched = "The matched view, " + view.image + ", was taken in " + view.place;
  if (!answer.place || view.place === answer.place) return matched + ".";
  const why = (answer.details || {}).place_note;
  return matched + "; you are in " + answer.place + ", next to it" + (why ? " (" + why + ")." : ".");
}

// "Follow me": the camera's stream tracked through a session, a frame every FRAME_MS (one
// at a time, so the frames keep their order), the trail drawn on the top view. The page's
// address may ask for another period: /?every=MS, 100-10000 ms (a slow phone, a quick walk).
function framePeriod() {
  const asked = Number(new URLSearchParams(window.location.search).get("every"));
  return Number.isFinite(asked) && asked >= 100 ? Math.min(asked, 10000) : 500;
}
const FRAME_MS = framePeriod();
window.visloc.frameMs = FRAME_MS;
let follow = null;
window.visloc.trail = [];

function isLocalized(a) { return a.status === "localized" || a.status === "localized_place_only"; }

function describeTracked(a) {
  if (a.status === "localized") return "Following you: you are in " + a.place + ".";
  if (a.status === "localized_place_only") return "Following you: you are in " + a.place + " (no camera pose: " + a.reason + ").";
  if (a.status === "ambiguous") return "Not sure: perhaps " + a.place + ". Keep moving.";
  if (a.status === "lost") return "Lost: looking over the whole map.";
  return "Looking for where you are...";
}

// The trail: the tracked camera's positions as the tracker smooths them (frame.trail; the
// matched views' on a map without poses), a piece per stretch the stream stayed localized:
// a gap where it was lost or unsure.
function drawTrail() {
  drawMap();
  const pieces = follow ? follow.pieces.filter(piece => piece.length) : [];
  ctx.strokeStyle = "#d00"; ctx.lineWidth = 3;
  for (const piece of pieces) {
    ctx.beginPath();
    piece.forEach(([x, y], k) => { const [u, v] = frame.px(x, y); k ? ctx.lineTo(u, v) : ctx.moveTo(u, v); });
    ctx.stroke();
  }
  if (pieces.length) {
    const last = pieces[pieces.length - 1];
    const [u, v] = frame.px(...last[last.length - 1]);
    ctx.fillStyle = "#d00"; ctx.beginPath(); ctx.arc(u, v, 6, 0, 2 * Math.PI); ctx.fill();
  }
  window.visloc.trailPieces = pieces.length;
}

function showTracked(a) {
  follow.frames += 1;
  const status = document.getElementById("status");
  status.className = isLocalized(a) ? "localized" : (a.status === "lost" ? "not_found" : "ambiguous");
  status.textContent = describeTracked(a);
  let point = null;
  if (map.metric) point = a.trail ? project(a.trail) : (a.camera_pose ? project(a.camera_pose.position) : null);
  else if (a.view_id !== null) { const image = map.images.find(i => i.id === a.view_id); if (image) point = [image.x, image.y]; }
  if (point && isLocalized(a)) { follow.trail.push(point); follow.pieces[follow.pieces.length - 1].push(point); }
  else if (!isLocalized(a) && follow.pieces[follow.pieces.length - 1].length) follow.pieces.push([]);
  drawTrail();
  setText("following", follow.frames + " frames");
  window.visloc.tracked = a;
  window.visloc.frames = follow.frames;
}

async function sendFrame() {
  const video = document.getElementById("camera");
  if (!follow || follow.busy || !video.videoWidth) return;
  follow.busy = true;
  const current = follow;
  try {
    const grab = document.createElement("canvas");
    grab.width = video.videoWidth; grab.height = video.videoHeight;
    grab.getContext("2d").drawImage(video, 0, 0);
    const blob = await new Promise(done => grab.toBlob(done, "image/jpeg", 0.9));
    const body = new FormData();
    body.append("image", blob, "frame.jpg");
    body.append("timestamp", ((performance.now() - current.started) / 1000).toFixed(3));
    const response = await fetch("/sessions/" + current.session + "/frames", {method: "POST", body, headers: headers()});
    const answer = await response.json();
    if (follow !== current) return;
    if (response.ok) showTracked(answer);
    else if (response.status === 404) { await stopFollow(); setText("following", "the session ended: start again"); }
    else setText("following", (answer.error || "error") + ": " + (answer.detail || response.status));
  } catch (problem) {
    setText("following", "the service did not answer: " + problem);
  } finally { current.busy = false; }
}

async function startFollow() {
  if (!navigator.mediaDevices || !navigator.mediaDevices.getUserMedia) {
    setText("following", "this browser gives the camera only to a secure page (https)"); return;
  }
  const opened = await fetch("/sessions", {method: "POST", headers: headers()});
  const reply = await opened.json();
  if (!opened.ok) { setText("following", (reply.error || "error") + ": " + (reply.detail || opened.status)); return; }
  let stream;
  try {
    stream = await navigator.mediaDevices.getUserMedia({video: {facingMode: "environment"}, audio: false});
  } catch (problem) {
    fetch("/sessions/" + reply.session, {method: "DELETE", headers: headers()});
    setText("following", "no camera: " + problem); return;
  }
  const video = document.getElementById("camera");
  video.srcObject = stream;
  video.hidden = false;  // the camera's preview, while following
  await video.play();
  follow = {session: reply.session, stream, trail: [], pieces: [[]], frames: 0, busy: false, started: performance.now()};
  window.visloc.trail = follow.trail;
  follow.timer = setInterval(sendFrame, FRAME_MS);
  setText("follow", "Stop");
  window.visloc.state = "following";
}

async function stopFollow() {
  const current = follow;
  follow = null;
  clearInterval(current.timer);
  current.stream.getTracks().forEach(track => track.stop());
  document.getElementById("camera").hidden = true;
  setText("follow", "Follow me");
  // A frame still on its way would find its session gone (a 404 the browser reports): the
  // session is closed once it is answered (at most the service's deadline later).
  for (let waited = 0; current.busy && waited < 30000; waited += 50) {
    await new Promise(done => setTimeout(done, 50));
  }
  window.visloc.state = "ready";
  await fetch("/sessions/" + current.session, {method: "DELETE", headers: headers()});
}

// One start at a time: a second click while the camera opens must not open a second session.
let starting = false;
document.getElementById("follow").addEventListener("click", async () => {
  if (follow) return stopFollow();
  if (starting) return;
  starting = true;
  try { await startFollow(); } finally { starting = false; }
});
loadMap();
</script></body></html>
"""
