// boxpush live view: draws the server's snapshots (docs/view.md) on a canvas and in tables.
// Map frame: x right, y up, metres; the canvas fits the scenario's arena.
"use strict";

const LOCALISATION = { tracking: "#00a000", dead_reckoning: "#828282", lost: "#dc0000",
                       relocalising: "#ff8c00", ambiguous: "#ff8c00" };
const PHASE = { idle: "#d9d9d9", look: "#bcbddc", approach: "#9ecae1", push: "#3182bd",
                reposition: "#c6dbef", wait: "#fdd49e", done: "#a1d99b", stalled: "#fc9272",
                failed: "#de2d26" };
const GOAL = { put: "#999999", pending: "#999999", assigned: "#e6850e", pushing: "#1f6fd1",
               delivered: "#18a318", failed: "#d62728", cancelled: "#bbbbbb" };
const SIGMA = 2;          // ellipses at 2 standard deviations
const MIN_ELLIPSE_PX = 3; // a tight ellipse still shows
const TICK_M = 0.35;      // a robot's heading tick
const POLL_MS = 300;      // scan and camera requests for the selected robot

const view = { scene: null, snap: null, selected: "", scan: null, ws: null,
               xf: null, waiting: { scan: false, camera: false } };
const $ = (id) => document.getElementById(id);
const canvas = $("map");
const ctx = canvas.getContext("2d");

// --- geometry ---------------------------------------------------------------------------

function transform() {
  const a = view.scene ? view.scene.arena : { origin: [0, 0], width_m: 10, depth_m: 8 };
  const rect = canvas.getBoundingClientRect();
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(rect.width * dpr)), h = Math.max(1, Math.round(rect.height * dpr));
  if (canvas.width !== w || canvas.height !== h) { canvas.width = w; canvas.height = h; }
  const margin = 14 * dpr;
  const s = Math.min((w - 2 * margin) / a.width_m, (h - 2 * margin) / a.depth_m);
  const ox = (w - s * a.width_m) / 2, oy = (h - s * a.depth_m) / 2;
  const [x0, y0] = a.origin;
  return { s, dpr,
           px: (x, y) => [ox + (x - x0) * s, h - oy - (y - y0) * s],   // map -> device px
           map: (u, v) => [x0 + (u - ox) / s, y0 + (h - oy - v) / s] }; // device px -> map
}

function ellipse(P) { // 2x2 covariance -> semi-axes (m) at SIGMA and the major axis angle
  const a = P[0][0], b = P[0][1], c = P[1][1];
  const mean = (a + c) / 2, d = Math.sqrt(Math.max(0, ((a - c) / 2) ** 2 + b * b));
  const l1 = Math.max(0, mean + d), l2 = Math.max(0, mean - d);
  const angle = Math.abs(b) < 1e-15 ? (a >= c ? 0 : Math.PI / 2) : Math.atan2(l1 - a, b);
  return { major: SIGMA * Math.sqrt(l1), minor: SIGMA * Math.sqrt(l2), angle };
}

function corners(x, y, th, L, W) {
  const c = Math.cos(th), s = Math.sin(th);
  return [[L / 2, -W / 2], [L / 2, W / 2], [-L / 2, W / 2], [-L / 2, -W / 2]]
    .map(([u, v]) => [x + c * u - s * v, y + s * u + c * v]);
}

// --- drawing ----------------------------------------------------------------------------

function polygon(xf, pts, close = true) {
  ctx.beginPath();
  pts.forEach(([x, y], i) => { const [u, v] = xf.px(x, y); i ? ctx.lineTo(u, v) : ctx.moveTo(u, v); });
  if (close) ctx.closePath();
}

function drawEllipse(xf, x, y, P, colour, width) {
  const e = ellipse(P);
  const [u, v] = xf.px(x, y);
  ctx.beginPath();
  ctx.ellipse(u, v, Math.max(MIN_ELLIPSE_PX * xf.dpr, e.major * xf.s),
              Math.max(MIN_ELLIPSE_PX * xf.dpr, e.minor * xf.s), -e.angle, 0, 2 * Math.PI);
  ctx.strokeStyle = colour; ctx.lineWidth = width * xf.dpr; ctx.stroke();
}

function label(xf, text, x, y, colour, dx = 6, dy = -6) {
  const [u, v] = xf.px(x, y);
  ctx.fillStyle = colour; ctx.font = `${12 * xf.dpr}px system-ui, sans-serif`;
  ctx.fillText(text, u + dx * xf.dpr, v + dy * xf.dpr);
}

function boxSize(b) {
  return b && b.length_m > 0 ? [b.length_m, b.width_m] : view.scene.default_box_size_m;
}

function drawArena(xf) {
  const a = view.scene.arena, [x0, y0] = a.origin;
  polygon(xf, [[x0, y0], [x0 + a.width_m, y0], [x0 + a.width_m, y0 + a.depth_m], [x0, y0 + a.depth_m]]);
  ctx.fillStyle = "#f4f4f2"; ctx.fill();
  ctx.strokeStyle = "#3c3c3c"; ctx.lineWidth = 3 * xf.dpr; ctx.stroke();
  ctx.strokeStyle = "#e2e2e0"; ctx.lineWidth = 1 * xf.dpr; // 1 m grid
  for (let x = Math.ceil(x0) ; x < x0 + a.width_m; x++) { polygon(xf, [[x, y0], [x, y0 + a.depth_m]], false); ctx.stroke(); }
  for (let y = Math.ceil(y0) ; y < y0 + a.depth_m; y++) { polygon(xf, [[x0, y], [x0 + a.width_m, y]], false); ctx.stroke(); }
  for (const ob of view.scene.obstacles) {
    polygon(xf, ob, ob.length > 2);
    ctx.fillStyle = "#969696"; ctx.strokeStyle = "#6e6e6e"; ctx.lineWidth = 2 * xf.dpr;
    if (ob.length > 2) ctx.fill();
    ctx.stroke();
  }
}

function drawGoal(xf, g, boxes) {
  const colour = GOAL[g.state] || "#999";
  const [L, W] = boxSize(boxes.get(g.box_id));
  ctx.setLineDash([6 * xf.dpr, 4 * xf.dpr]);
  polygon(xf, corners(g.x, g.y, g.theta, L, W));
  ctx.strokeStyle = colour; ctx.lineWidth = 2 * xf.dpr; ctx.stroke();
  ctx.setLineDash([]);
  const [u, v] = xf.px(g.x, g.y);
  ctx.beginPath(); ctx.arc(u, v, Math.max(2 * xf.dpr, g.tolerance_m * xf.s), 0, 2 * Math.PI);
  ctx.lineWidth = 1 * xf.dpr; ctx.stroke();
  label(xf, `${g.id} ${g.state}`, g.x - L / 2, g.y - W / 2, colour, 0, 14);
}

function drawBox(xf, b) {
  const [L, W] = boxSize(b);
  const cs = corners(b.x, b.y, b.theta, L, W);
  const stroke = b.state === "stale" ? "#a0a0a0" : "#111";
  polygon(xf, cs);
  ctx.fillStyle = b.state === "stale" ? "#e6e6e680" : "#c8c8c8a0"; ctx.fill();
  if (b.state === "tentative") ctx.setLineDash([4 * xf.dpr, 3 * xf.dpr]);
  ctx.strokeStyle = stroke; ctx.lineWidth = 1.5 * xf.dpr; ctx.stroke();
  ctx.setLineDash([]);
  const layout = view.scene.face_layout;
  if (b.heading_known && layout) { // side i of corners() is face +x, +y, -x, -y
    for (let i = 0; i < 4; i++) {
      if (!b.faces.includes(layout[i])) continue;
      polygon(xf, [cs[i], cs[(i + 1) % 4]], false);
      ctx.strokeStyle = view.scene.colours[layout[i]] || "#000"; ctx.lineWidth = 4 * xf.dpr; ctx.stroke();
    }
  }
  drawEllipse(xf, b.x, b.y, b.cov_xy, stroke, 1);
  label(xf, b.id, b.x, b.y, stroke, 4, -4);
  b.faces.forEach((f, i) => { // the colours seen, as swatches under the id
    const [u, v] = xf.px(b.x, b.y);
    ctx.fillStyle = view.scene.colours[f] || "#000";
    ctx.fillRect(u + (4 + 9 * i) * xf.dpr, v + 2 * xf.dpr, 7 * xf.dpr, 7 * xf.dpr);
  });
}

function radius(id) {
  const r = view.scene.robots.find((r) => r.id === id);
  return r ? r.radius_m : 0.2;
}

function drawRobot(xf, r) {
  const colour = r.gone ? "#bbbbbb" : (LOCALISATION[r.localisation] || "#828282");
  const [u, v] = xf.px(r.x, r.y);
  ctx.beginPath(); ctx.arc(u, v, radius(r.id) * xf.s, 0, 2 * Math.PI);
  ctx.fillStyle = PHASE[r.phase] || "#eeeeee"; ctx.fill();
  ctx.strokeStyle = r.id === view.selected ? "#000" : "#555";
  ctx.lineWidth = (r.id === view.selected ? 3 : 1) * xf.dpr; ctx.stroke();
  const st = Math.min(Math.PI, SIGMA * r.sigma_theta_rad); // heading wedge at 2 sigma
  if (st * TICK_M * xf.s > 1) {
    ctx.beginPath(); ctx.moveTo(u, v);
    ctx.arc(u, v, TICK_M * xf.s, -r.theta - st, -r.theta + st);
    ctx.closePath(); ctx.fillStyle = colour + "40"; ctx.fill();
  }
  polygon(xf, [[r.x, r.y], [r.x + TICK_M * Math.cos(r.theta), r.y + TICK_M * Math.sin(r.theta)]], false);
  ctx.strokeStyle = colour; ctx.lineWidth = 2 * xf.dpr; ctx.stroke();
  drawEllipse(xf, r.x, r.y, r.cov_xy, colour, 2);
  label(xf, r.id, r.x + radius(r.id), r.y + radius(r.id), "#222", 2, -2);
}

function drawScan(xf) {
  const s = view.scan;
  if (!s || s.robot_id !== view.selected || !s.points) return;
  ctx.fillStyle = "#e0201ccc";
  const d = 2.5 * xf.dpr;
  for (const [x, y] of s.points) { const [u, v] = xf.px(x, y); ctx.fillRect(u - d / 2, v - d / 2, d, d); }
  const [lx, ly] = s.laser_pose;
  const [u, v] = xf.px(lx, ly);
  ctx.beginPath(); ctx.arc(u, v, 3 * xf.dpr, 0, 2 * Math.PI); ctx.fillStyle = "#e0201c"; ctx.fill();
}

function draw() {
  const xf = transform();
  view.xf = xf;
  ctx.setTransform(1, 0, 0, 1, 0, 0);
  ctx.clearRect(0, 0, canvas.width, canvas.height);
  if (!view.scene) return;
  drawArena(xf);
  const snap = view.snap;
  if (!snap) return;
  const boxes = new Map(snap.boxes.map((b) => [b.id, b]));
  snap.goals.forEach((g) => drawGoal(xf, g, boxes));
  snap.boxes.forEach((b) => drawBox(xf, b));
  drawScan(xf);
  snap.robots.filter((r) => r.has_pose).forEach((r) => drawRobot(xf, r));
}

// --- tables (the DOM says what is shown: data- attributes carry the values) ----------------

const fmt = (v, n = 3) => (typeof v === "number" ? v.toFixed(n) : "");
const deg = (rad) => (rad * 180 / Math.PI).toFixed(1);
const sigmaXY = (P) => Math.sqrt(Math.max(P[0][0], P[1][1])).toFixed(3);

function cells(tr, values) {
  tr.replaceChildren(...values.map((v) => { const td = document.createElement("td"); td.textContent = v; return td; }));
}

function fillRobots(snap) {
  const body = $("robots").tBodies[0];
  body.replaceChildren(...snap.robots.filter((r) => r.has_pose).map((r) => {
    const tr = document.createElement("tr");
    const [u, v] = view.xf ? view.xf.px(r.x, r.y) : [0, 0];
    const dpr = view.xf ? view.xf.dpr : 1;
    Object.assign(tr.dataset, { robotId: r.id, x: r.x, y: r.y, theta: r.theta, stamp: r.stamp,
                                localisation: r.localisation, behaviour: r.behaviour || "",
                                phase: r.phase || "", gone: r.gone,
                                // where the robot is on the canvas, CSS px from its top left
                                canvasX: (u / dpr).toFixed(1), canvasY: (v / dpr).toFixed(1) });
    if (r.gone) tr.classList.add("gone");
    if (r.id === view.selected) tr.classList.add("selected");
    cells(tr, [r.id, fmt(r.x), fmt(r.y), deg(r.theta), sigmaXY(r.cov_xy), r.localisation,
               r.behaviour || "", r.phase || ""]);
    tr.addEventListener("click", () => select(r.id));
    return tr;
  }));
}

function fillBoxes(snap) {
  $("boxes").tBodies[0].replaceChildren(...snap.boxes.map((b) => {
    const tr = document.createElement("tr");
    Object.assign(tr.dataset, { boxId: b.id, state: b.state, x: b.x, y: b.y, theta: b.theta,
                                faces: b.faces.join(" "), headingKnown: b.heading_known });
    cells(tr, [b.id, b.state, fmt(b.x), fmt(b.y), deg(b.theta), sigmaXY(b.cov_xy),
               b.faces.join(" ") + (b.heading_known ? "" : " (heading ?)"), b.robots.join(" ")]);
    return tr;
  }));
}

function fillGoals(snap) {
  $("goals").tBodies[0].replaceChildren(...snap.goals.map((g) => {
    const tr = document.createElement("tr");
    Object.assign(tr.dataset, { goalId: g.id, state: g.state, boxId: g.box_id, x: g.x, y: g.y });
    tr.title = g.reason;
    cells(tr, [g.id, g.state, g.box_id, `${fmt(g.x, 2)}, ${fmt(g.y, 2)}, ${deg(g.theta)}\u00b0`,
               fmt(g.error_m), g.robots.join(" ")]);
    return tr;
  }));
}

function show(snap) {
  view.snap = snap;
  document.title = snap.title;
  $("heading").textContent = snap.title;
  $("clock").dataset.simTime = snap.sim_time_s;
  $("clock").textContent = `t = ${snap.sim_time_s.toFixed(1)} s`;
  const c = snap.counts;
  $("counts").textContent = `boxes: ${c.confirmed} confirmed, ${c.tentative} tentative, ` +
    `${c.stale} stale; goals: ${c.delivered}/${c.goals} delivered; ` +
    `messages ${c.messages}, rejected ${c.rejected}`;
  draw();
  fillRobots(snap); fillBoxes(snap); fillGoals(snap);
}

// --- the selected robot: scan and camera, asked for while it is selected --------------------

function ask(type) {
  if (!view.selected || view.waiting[type] || !view.ws || view.ws.readyState !== WebSocket.OPEN) return;
  view.waiting[type] = true;
  view.ws.send(JSON.stringify({ type, robot_id: view.selected }));
}

function select(id) {
  view.selected = id; view.scan = null;
  $("selected").dataset.robotId = id;
  $("selected-id").textContent = id || "(none: click one)";
  $("camera").removeAttribute("src");
  $("scan-info").dataset.points = "0";
  ask("scan"); ask("camera");
  if (view.snap) show(view.snap);
}

function answer(msg) {
  view.waiting[msg.type] = false;
  if (msg.robot_id === view.selected) {
    if (msg.type === "scan") {
      const info = $("scan-info");
      if (msg.error) { info.textContent = `scan: ${msg.error}`; }
      else {
        view.scan = msg;
        info.dataset.points = msg.points.length; info.dataset.stamp = msg.stamp;
        info.textContent = `scan t = ${msg.stamp.toFixed(2)} s: ${msg.points.length} hits of ` +
          `${msg.ranges.length} beams (placed by the pose at t = ${msg.pose_stamp.toFixed(2)} s)`;
        draw();
      }
    } else {
      const info = $("camera-info");
      if (msg.error) { info.textContent = `camera: ${msg.error}`; }
      else {
        $("camera").src = `data:${msg.mime};base64,${msg.data}`;
        info.dataset.stamp = msg.stamp;
        info.textContent = `camera t = ${msg.stamp.toFixed(2)} s, ${msg.width} x ${msg.height}`;
      }
    }
  }
  setTimeout(() => ask(msg.type), POLL_MS);
}

canvas.addEventListener("click", (ev) => {
  if (!view.snap || !view.xf) return;
  const rect = canvas.getBoundingClientRect();
  const dpr = view.xf.dpr;
  const u = (ev.clientX - rect.left) * dpr, v = (ev.clientY - rect.top) * dpr;
  let best = "", bestD = Infinity;
  for (const r of view.snap.robots.filter((r) => r.has_pose)) {
    const [ru, rv] = view.xf.px(r.x, r.y);
    const d = Math.hypot(ru - u, rv - v);
    if (d < bestD && d <= Math.max(radius(r.id) * view.xf.s, 8 * dpr) + 4 * dpr) { best = r.id; bestD = d; }
  }
  select(best);
});

// --- the WebSocket --------------------------------------------------------------------------

function connect() {
  const ws = new WebSocket(`${location.protocol === "https:" ? "wss" : "ws"}://${location.host}/ws`);
  view.ws = ws;
  const conn = $("conn");
  ws.onopen = () => { conn.dataset.state = "open"; conn.textContent = "live"; };
  ws.onmessage = (ev) => {
    const msg = JSON.parse(ev.data);
    if (msg.type === "hello") { view.scene = msg.scenario; view.waiting = { scan: false, camera: false }; select(view.selected); }
    else if (msg.type === "snapshot") show(msg);
    else if (msg.type === "scan" || msg.type === "camera") answer(msg);
    else if (msg.type === "error") console.warn("boxpush view:", msg.message);
  };
  ws.onclose = () => {
    conn.dataset.state = "closed"; conn.textContent = "disconnected: retrying";
    setTimeout(connect, 1000);
  };
}

window.addEventListener("resize", () => { if (view.snap) show(view.snap); else draw(); });
connect();
