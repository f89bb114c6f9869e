// ifi-gateway dashboard: renders the newest message of each kind, pushed by server-sent
// events. Values are drawn at most once per animation frame; a link with no frame for
// STALE_MS is shown as stale (greyed, with a red banner) so no frozen number passes for live.
"use strict";

const STALE_MS = 1500;
const PLOT_WINDOW_MS = 5 * 60 * 1000;
const latest = {};          // kind -> newest message
const battery = [];         // [server time ms, main V, backup V]
let lastFrameAt = 0;        // performance.now() of the newest frame
let clockOffset = 0;        // server time - local time, ms
let dirty = false;

const $ = (id) => document.getElementById(id);

function build() {
  const pwms = $("pwms");
  for (let i = 1; i <= 16; i++) {
    pwms.insertAdjacentHTML("beforeend",
      `<div class="pwm" id="pwm-${i}"><span>PWM ${i}</span>` +
      `<div class="bar"><div class="fill"></div></div><span class="value">-</span></div>`);
  }
  const ub = $("user-bytes");
  for (let i = 1; i <= 6; i++) ub.insertAdjacentHTML("beforeend", `<span id="user-byte-${i}">-</span>`);
  const br = $("breakers");
  for (let i = 1; i <= 28; i++) br.insertAdjacentHTML("beforeend", `<div class="breaker" id="breaker-${i}">${i}</div>`);
  const ports = $("ports");
  for (let p = 1; p <= 4; p++) {
    ports.insertAdjacentHTML("beforeend",
      `<div class="port" id="port-${p}"><h3>Port ${p}</h3>` +
      `<div class="pad"><div class="dot"></div></div>` +
      `<div class="pwm wheel"><span>wheel</span><div class="bar"><div class="fill"></div></div><span class="value">-</span></div>` +
      `<div class="pwm aux"><span>aux</span><div class="bar"><div class="fill"></div></div><span class="value">-</span></div>` +
      `<div>${["trigger", "top", "aux1", "aux2"].map((b) => `<span class="btn" data-btn="${b}">${b}</span>`).join("")}</div>` +
      `<div class="xy">x <span class="x">-</span> y <span class="y">-</span></div></div>`);
  }
}

function setBar(el, v) {
  // Centred on 127: the fill grows left or right of the middle line.
  const fill = el.querySelector(".fill");
  const off = Math.max(-1, Math.min(1, (v - 127) / 127));
  fill.style.left = off < 0 ? `${50 + off * 50}%` : "50%";
  fill.style.width = `${Math.abs(off) * 50}%`;
  el.parentElement.querySelector(".value").textContent = v;
}

function text(id, v) { const el = $(id); if (el) el.textContent = v; }
function cls(id, name, on) { const el = $(id); if (el) el.classList.toggle(name, !!on); }

function renderRc() {
  const leg = latest.legacy, ext = latest.extended, st = latest.status;
  const any = st || ext || leg;
  $("rc-view").hidden = !any;
  if (!any) return;
  if (leg) leg.pwm.forEach((v, i) => setBar($(`pwm-${i + 1}`).querySelector(".bar"), v));
  if (ext) {
    setBar($("pwm-15").querySelector(".bar"), ext.pwm15);
    setBar($("pwm-16").querySelector(".bar"), ext.pwm16);
    ext.user_bytes.forEach((v, i) => text(`user-byte-${i + 1}`, v));
    const tripped = new Set(ext.breakers_tripped);
    for (let i = 1; i <= 28; i++) cls(`breaker-${i}`, "tripped", tripped.has(i));
    cls("alarm-breaker", "active", ext.breaker_alarm || tripped.size > 0);
  }
  if (st) {
    text("main-volts", st.main_battery_volts.toFixed(2));
    text("backup-volts", st.backup_battery_volts.toFixed(2));
    text("main-raw", st.main_battery_raw);
    text("backup-raw", st.backup_battery_raw);
    text("master-error", st.master_error);
    text("user-error", st.user_error);
    text("user-warning", st.user_warning);
    text("rc-version", st.rc_version);
  }
  for (const [name, on] of Object.entries(any.leds)) cls(`led-${name}`, "on", on);
  const f = any.aux_flags;
  cls("alarm-dead_main_battery", "active", f.dead_main_battery);
  cls("alarm-low_main_battery", "active", f.low_main_battery);
  cls("alarm-low_backup_battery", "active", f.low_backup_battery);
  cls("alarm-code_violation", "active", f.code_violation);
  cls("alarm-no_rx", "active", !f.valid_rx);
  drawPlot();
}

function renderOi() {
  const oi = latest.oi;
  $("oi-view").hidden = !oi;
  if (!oi) return;
  oi.ports.forEach((p, i) => {
    const el = $(`port-${i + 1}`);
    const dot = el.querySelector(".dot");
    dot.style.left = `${(p.x / 255) * 100}%`;
    dot.style.top = `${(1 - p.y / 255) * 100}%`;
    setBar(el.querySelector(".wheel .bar"), p.wheel);
    setBar(el.querySelector(".aux .bar"), p.aux);
    el.querySelector(".x").textContent = p.x;
    el.querySelector(".y").textContent = p.y;
    for (const b of el.querySelectorAll(".btn")) b.classList.toggle("on", !!p[b.dataset.btn]);
  });
}

function renderLink() {
  const frame = latest.status || latest.extended || latest.legacy || latest.oi;
  // The health of the gateway serving the robot on screen, else the newest of any.
  const healths = Object.keys(latest).filter((k) => k.startsWith("health:")).map((k) => latest[k])
    .sort((a, b) => b.time_ns - a.time_ns);
  const h = (frame && healths.find((x) => x.team === frame.team)) || healths[0];
  if (frame) { text("team", `team ${frame.team}`); text("channel", `channel ${frame.channel}`); }
  if (!h) return;
  text("gw-name", h.name);
  text("gw-source", h.source);
  text("gw-source-state", h.source_state + (h.source_error ? ` (${h.source_error})` : ""));
  text("gw-mode", h.detected_mode || "?");
  text("gw-rates", Object.entries(h.rates_hz).filter(([, v]) => v > 0)
    .map(([k, v]) => `${k} ${v.toFixed(1)}` + (h.expected_rates_hz[k] ? ` of ${h.expected_rates_hz[k].toFixed(1)}` : ""))
    .join(", ") || "none");
  text("gw-resyncs", h.resyncs);
  text("gw-discarded", h.bytes_discarded);
  text("gw-reconnects", h.reconnects);
}

function drawPlot() {
  const c = $("battery-plot"), g = c.getContext("2d");
  const w = c.width, hgt = c.height, lo = 6, hi = 14;
  g.clearRect(0, 0, w, hgt);
  g.fillStyle = "#777"; g.font = "11px sans-serif";
  for (let v = lo; v <= hi; v += 2) {
    const y = hgt - ((v - lo) / (hi - lo)) * hgt;
    g.fillRect(0, y, w, 0.5);
    g.fillText(`${v} V`, 2, Math.max(10, y - 2));
  }
  const now = Date.now() + clockOffset;
  const line = (idx, colour) => {
    g.strokeStyle = colour; g.beginPath();
    let started = false;
    for (const p of battery) {
      const x = w - ((now - p[0]) / PLOT_WINDOW_MS) * w;
      if (x < 0) continue;
      const y = hgt - ((p[idx] - lo) / (hi - lo)) * hgt;
      if (started) g.lineTo(x, y); else { g.moveTo(x, y); started = true; }
    }
    g.stroke();
  };
  line(1, "#3d8bfd");
  line(2, "#f5c518");
}

// The team map's named values (frames carry them as `named` when a map is known), one row
// per key from the newest frame carrying it; text goes in through textContent only.
const namedRows = new Map();
function renderNamed() {
  const frames = ["oi", "legacy", "extended", "status"].map((k) => latest[k])
    .filter((m) => m && Array.isArray(m.named))
    .sort((a, b) => a.server_time_ms - b.server_time_ms);
  const values = new Map();
  for (const m of frames) for (const v of m.named) values.set(v.key, v);
  $("named-view").hidden = values.size === 0;
  for (const [key, v] of values) {
    let row = namedRows.get(key);
    if (!row) {
      row = document.createElement("tr");
      for (let i = 0; i < 3; i++) row.appendChild(document.createElement(i ? "td" : "th"));
      row.children[0].textContent = key;
      row.dataset.key = key;
      $("named").appendChild(row);
      namedRows.set(key, row);
    }
    const shown = v.label !== null ? v.label
      : (typeof v.value === "number" && !Number.isInteger(v.value) ? v.value.toFixed(3) : String(v.value))
        + (v.unit ? ` ${v.unit}` : "");
    row.children[1].textContent = shown;
    row.children[2].textContent = `raw ${v.raw}`;
  }
}

function render() {
  dirty = false;
  renderRc();
  renderOi();
  renderLink();
  renderNamed();
}

function schedule() { if (!dirty) { dirty = true; requestAnimationFrame(render); } }

function accept(msg) {
  const kind = msg.frame || (msg.source_state !== undefined ? `health:${msg.name}` : null);
  if (!kind) return;
  latest[kind] = msg;
  if (msg.frame) {
    if (latest.status && latest.status.team !== msg.team) battery.length = 0;  // a new robot
    lastFrameAt = performance.now();
    if (msg.frame === "status") {
      battery.push([msg.server_time_ms, msg.main_battery_volts, msg.backup_battery_volts]);
      while (battery.length && msg.server_time_ms - battery[0][0] > PLOT_WINDOW_MS) battery.shift();
    }
  }
  schedule();
}

function checkStale() {
  const state = $("state");
  let s, label;
  if (!lastFrameAt) { s = "waiting"; label = "waiting for data"; }
  else {
    const age = performance.now() - lastFrameAt;
    text("age", `${(age / 1000).toFixed(1)} s ago`);
    if (age > STALE_MS) { s = "stale"; label = `STALE: no data for ${(age / 1000).toFixed(0)} s`; }
    else { s = "live"; label = "live"; }
  }
  state.dataset.state = s;
  document.body.dataset.state = s;
  state.textContent = label;
}

function connect() {
  const es = new EventSource("/events");
  es.addEventListener("snapshot", (e) => {
    const snap = JSON.parse(e.data);
    clockOffset = snap.server_time_ms - Date.now();
    battery.length = 0;
    for (const p of snap.battery) battery.push(p);
    for (const [kind, msg] of Object.entries(snap.latest)) {
      latest[kind] = msg;
      if (msg.frame) {  // a frame already some time old counts from when it arrived
        const at = performance.now() - (snap.server_time_ms - msg.server_time_ms);
        lastFrameAt = Math.max(lastFrameAt, at);
      }
    }
    schedule();
  });
  es.addEventListener("message", (e) => accept(JSON.parse(e.data)));
  // EventSource reconnects by itself; staleness shows meanwhile.
}

build();
connect();
setInterval(checkStale, 250);
