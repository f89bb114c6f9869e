// ifi-gateway dashboard: renders the newest message of each kind, pushed by server-sent
// events. Values are drawn at most once per animation frame; a link with no frame for
// STALE_MS is shown as stale (greyed, with a red banner) so no frozen number passes for live.
// Every age is counted on the server's clock from when the server received the message, so a
// page opened long after the data stopped shows it stale at once, with its real age.
// Text from the network only ever goes into textContent, never into HTML, and loses its
// control, format and separator characters first (bidi overrides, zero-width, U+2028).
// Two Zenoh sessions publishing for the team shown mix their values: a banner says so and
// offers the choice of the gateway to follow (the server's --gateway).
// The address says what the page shows: /overview (a card per robot), /team/N (team N), or
// / (the robot the server follows). Plots keep one point per PLOT_STEP_MS (the server's rule,
// applied here to live frames too), filled from the server's series, which the gateway's
// history fills. While the gateway followed replays, a timeline sends it commands.
"use strict";

let STALE_MS = 1500;
const HEALTH_STALE_MS = 3000;  // health comes once a second
const PLOT_WINDOW_MS = 5 * 60 * 1000;
const latest = {};          // frame kind -> newest message
let gateways = [];          // [{name, alive, health_at_ms, health}] from the server
const battery = [];         // [server time ms, main V, backup V]
let lastFrameMs = null;     // server time the newest frame arrived, ms
let clockOffset = 0;        // server time - local time, ms
let dirty = false;
let serverStatus = "";      // what ifi-web itself waits for, e.g. its router
let conflict = null;        // {team, sessions, gateways, pinned} or {pinned, ignored}
let robots = [];            // the overview's cards, live first, from the server
let fields = {};            // frame kind -> plottable field paths
let PLOT_STEP_MS = 500;
const MAX_PLOTS = 6;
const plots = [];           // {field, kind, path, points: [[server ms, value]], canvas}
const OVERVIEW = location.pathname === "/overview";
const TEAM_IN_PATH = /^\/team\/(\d{1,4})$/.exec(location.pathname);
const PAGE_TEAM = TEAM_IN_PATH ? Number(TEAM_IN_PATH[1]) : null;
let shownTeam = PAGE_TEAM;  // the team on screen (the server's followed one on /)

const UNSAFE = /[\p{Cc}\p{Cf}\p{Zl}\p{Zp}\p{Cs}]/gu;
const clean = (v) => (typeof v === "string" ? v.replace(UNSAFE, "") : v);

const serverNow = () => Date.now() + clockOffset;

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
      `<div class="port" id="port-${p}"><h3>Port ${p} <span class="state"></span></h3>` +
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

function text(id, v) { const el = $(id); if (el) el.textContent = clean(v); }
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

// A joystick port reads 255 on all four axes when nothing is plugged in (PROTOCOL.md).
const unplugged = (p) => p.x === 255 && p.y === 255 && p.wheel === 255 && p.aux === 255;
// 0..254 across the pad, the dot's centre kept half a dot from each edge, so it stays inside.
const padPos = (v) => `calc(7px + (100% - 14px) * ${Math.max(0, Math.min(254, v)) / 254})`;

function renderOi() {
  const oi = latest.oi;
  $("oi-view").hidden = !oi;
  if (!oi) return;
  oi.ports.forEach((p, i) => {
    const el = $(`port-${i + 1}`);
    const off = unplugged(p);
    el.classList.toggle("unplugged", off);
    el.querySelector(".state").textContent = off ? "unplugged" : "";
    const dot = el.querySelector(".dot");
    dot.hidden = off;
    dot.style.left = padPos(p.x);
    dot.style.top = padPos(254 - p.y);
    if (off) {
      for (const v of el.querySelectorAll(".value, .x, .y")) v.textContent = "-";
      for (const f of el.querySelectorAll(".fill")) f.style.width = "0";
    } else {
      setBar(el.querySelector(".wheel .bar"), p.wheel);
      setBar(el.querySelector(".aux .bar"), p.aux);
      el.querySelector(".x").textContent = p.x;
      el.querySelector(".y").textContent = p.y;
    }
    for (const b of el.querySelectorAll(".btn")) b.classList.toggle("on", !off && !!p[b.dataset.btn]);
  });
}

// The gateway serving the robot on screen, else the live one heard last, else any.
function currentGateway() {
  const frame = latest.status || latest.extended || latest.legacy || latest.oi;
  const team = shownTeam !== null ? shownTeam : frame ? frame.team : null;
  const withHealth = gateways.filter((g) => g.health).sort((a, b) => b.health_at_ms - a.health_at_ms);
  const serving = withHealth.filter((g) => g.health.team === team);
  if (PAGE_TEAM !== null) return serving.find((g) => g.alive) || serving[0];
  return serving.find((g) => g.alive) || serving[0]
    || withHealth.find((g) => g.alive) || withHealth[0] || gateways[0];
}

function renderLink() {
  const frame = latest.status || latest.extended || latest.legacy || latest.oi;
  if (frame) { text("team", `team ${frame.team}`); text("channel", `channel ${frame.channel}`); }
  const g = currentGateway();
  if (!g) return;
  text("gw-name", g.name);
  text("gw-link", g.alive ? "connected" : "gone (its liveliness token went away)");
  cls("gw-link", "bad", !g.alive);
  const h = g.health;
  if (!h) return;
  text("gw-source", h.source);
  text("gw-source-state", h.source_state + (h.source_error ? ` (${h.source_error})` : ""));
  text("gw-mode", h.detected_mode || "?");
  text("gw-rates", Object.entries(h.rates_hz).filter(([, v]) => v > 0)
    .map(([k, v]) => `${k} ${v.toFixed(1)}` + (h.expected_rates_hz[k] ? ` of ${h.expected_rates_hz[k].toFixed(1)}` : ""))
    .join(", ") || "none");
  text("gw-resyncs", h.resyncs);
  text("gw-discarded", h.bytes_discarded);
  text("gw-reconnects", h.reconnects);
  const age = serverNow() - g.health_at_ms;
  text("gw-health-age", `${(age / 1000).toFixed(1)} s ago`);
  // Rates and state are the gateway's last word: once it is gone or silent they are history.
  const old = !g.alive || age > HEALTH_STALE_MS;
  cls("gw-health-age", "bad", old);
  $("link").dataset.state = old ? "stale" : "live";
}

const PLOT = { left: 40, right: 8, top: 8, bottom: 20 };  // margins for the labels

function drawPlot() {
  drawChart($("battery-plot"), [{ points: battery, idx: 1, colour: "#3d8bfd" },
    { points: battery, idx: 2, colour: "#f5c518" }], 6, 14, 2, " V");
}

// Lines over the last PLOT_WINDOW_MS on a fixed scale, clipped inside the axes.
function drawChart(c, lines, lo, hi, tick, unit) {
  const g = c.getContext("2d");
  const w = c.width, hgt = c.height;
  const x0 = PLOT.left, x1 = w - PLOT.right, y0 = PLOT.top, y1 = hgt - PLOT.bottom;
  const xOf = (ago) => x1 - (ago / PLOT_WINDOW_MS) * (x1 - x0);
  const yOf = (v) => y1 - ((v - lo) / (hi - lo)) * (y1 - y0);
  g.clearRect(0, 0, w, hgt);
  g.font = "11px sans-serif";
  g.fillStyle = "#555";
  g.textBaseline = "middle"; g.textAlign = "right";
  for (let v = lo; v <= hi + 1e-9; v += tick) {
    g.fillStyle = "#3a404a"; g.fillRect(x0, Math.round(yOf(v)), x1 - x0, 1);
    g.fillStyle = "#9fb3c8"; g.fillText(`${+v.toFixed(2)}${unit}`, x0 - 4, yOf(v));
  }
  g.textBaseline = "top"; g.textAlign = "center";
  for (let m = 0; m <= 5; m++) {  // a time axis: minutes before now
    const x = xOf(m * 60000);
    g.fillStyle = "#3a404a"; g.fillRect(Math.round(x), y0, 1, y1 - y0);
    g.fillStyle = "#9fb3c8";
    g.textAlign = m === 0 ? "right" : m === 5 ? "left" : "center";
    g.fillText(m === 0 ? "now" : `-${m} min`, x, y1 + 4);
  }
  const now = serverNow();
  g.save();
  g.beginPath(); g.rect(x0, y0, x1 - x0, y1 - y0); g.clip();  // the trace stays off the labels
  g.lineWidth = 1.5;
  const line = (points, idx, colour) => {
    g.strokeStyle = colour; g.beginPath();
    let started = false;
    for (const p of points) {
      const ago = now - p[0];
      if (ago > PLOT_WINDOW_MS) continue;
      const x = xOf(ago), y = yOf(p[idx]);
      if (started) g.lineTo(x, y); else { g.moveTo(x, y); started = true; }
    }
    g.stroke();
  };
  for (const l of lines) line(l.points, l.idx, l.colour);
  g.restore();
}

// -- plots of any field ------------------------------------------------------------------

// A field's value in a frame: "pwm/3" is pwm[2], "ports/1/x" ports[0].x, "named/KEY" the
// named value KEY; booleans count 0/1.
function valueAt(msg, path) {
  const parts = path.split("/");
  if (parts[0] === "named") {
    const v = Array.isArray(msg.named) ? msg.named.find((n) => n.key === parts.slice(1).join("/")) : null;
    return v && typeof v.value === "number" ? v.value : typeof (v && v.value) === "boolean" ? +v.value : null;
  }
  let v = msg;
  for (const p of parts) {
    if (v === null || typeof v !== "object") return null;
    v = Array.isArray(v) ? v[Number(p) - 1] : v[p];
  }
  return typeof v === "boolean" ? +v : typeof v === "number" ? v : null;
}

// The rule the server decimates by: a point when at least PLOT_STEP_MS after the last kept.
function keep(points, t, v) {
  if (points.length && t - points[points.length - 1][0] < PLOT_STEP_MS) return;
  points.push([t, v]);
  while (points.length && t - points[0][0] > PLOT_WINDOW_MS) points.shift();
}

function fillFieldChoice() {
  const sel = $("plot-field");
  const have = new Set(Array.from(sel.options, (o) => o.value));
  const want = [];
  for (const [kind, paths] of Object.entries(fields)) for (const p of paths) want.push(`${kind}/${p}`);
  for (const k of ["oi", "legacy", "extended", "status"]) {
    const m = latest[k];
    if (m && Array.isArray(m.named)) for (const v of m.named) want.push(`${k}/named/${v.key}`);
  }
  for (const f of want) {
    if (have.has(f)) continue;
    const o = document.createElement("option");
    o.value = f; o.textContent = clean(f);
    sel.appendChild(o);
  }
}

function fetchSeries(plot) {
  if (shownTeam === null) return;
  fetch(`/series?team=${shownTeam}&field=${encodeURIComponent(plot.field)}`)
    .then((r) => (r.ok ? r.json() : null))
    .then((s) => {
      if (!s || !Array.isArray(s.points)) return;
      // The server's rows, then what came live after its newest.
      const last = s.points.length ? s.points[s.points.length - 1][0] : -Infinity;
      plot.points = s.points.concat(plot.points.filter((p) => p[0] - last >= PLOT_STEP_MS));
      schedule();
    });
}

function addPlot(field) {
  if (plots.length >= MAX_PLOTS || plots.some((p) => p.field === field)) return;
  const [kind, ...rest] = field.split("/");
  const box = document.createElement("div");
  box.className = "plot";
  box.dataset.field = field;
  const head = document.createElement("div");
  head.className = "plot-head";
  const name = document.createElement("span");
  name.textContent = clean(field);
  const now = document.createElement("span");
  now.className = "plot-value";
  const remove = document.createElement("button");
  remove.textContent = "remove";
  head.append(name, now, remove);
  const canvas = document.createElement("canvas");
  canvas.width = 520; canvas.height = 140;
  box.append(head, canvas);
  $("plots").appendChild(box);
  const plot = { field, kind, path: rest.join("/"), points: [], canvas, box, now };
  plots.push(plot);
  remove.addEventListener("click", () => {
    plots.splice(plots.indexOf(plot), 1);
    box.remove();
  });
  fetchSeries(plot);
}

function drawPlots() {
  const now = serverNow();
  for (const p of plots) {
    const shown = p.points.filter((q) => now - q[0] <= PLOT_WINDOW_MS);
    let lo = Math.min(...shown.map((q) => q[1])), hi = Math.max(...shown.map((q) => q[1]));
    if (!shown.length) { lo = 0; hi = 1; }
    if (hi - lo < 1e-9) { lo -= 1; hi += 1; }
    const tick = (hi - lo) / 4;
    drawChart(p.canvas, [{ points: shown, idx: 1, colour: "#3d8bfd" }], lo, hi, tick, "");
    const last = shown[shown.length - 1];
    p.now.textContent = last ? `now ${+last[1].toFixed(3)} · ${shown.length} points` : "no data yet";
    p.box.dataset.points = String(shown.length);
    p.box.dataset.spanMs = String(shown.length ? shown[shown.length - 1][0] - shown[0][0] : 0);
  }
}

// -- the overview and the picker ---------------------------------------------------------

const cardStale = (r) => r.stale || serverNow() - r.last_ms > STALE_MS;

function sparkline(values) {
  const ns = "http://www.w3.org/2000/svg";
  const svg = document.createElementNS(ns, "svg");
  svg.setAttribute("viewBox", "0 0 100 32");
  svg.setAttribute("preserveAspectRatio", "none");
  if (values.length > 1) {
    const lo = Math.min(6, ...values), hi = Math.max(14, ...values);
    const pts = values.map((v, i) => `${(i / (values.length - 1)) * 100},${30 - ((v - lo) / (hi - lo)) * 28}`);
    const line = document.createElementNS(ns, "polyline");
    line.setAttribute("points", pts.join(" "));
    line.setAttribute("fill", "none");
    line.setAttribute("stroke", "#3d8bfd");
    line.setAttribute("stroke-width", "1.5");
    line.setAttribute("vector-effect", "non-scaling-stroke");
    svg.appendChild(line);
  }
  return svg;
}

function el(tag, cls, txt) {
  const e = document.createElement(tag);
  if (cls) e.className = cls;
  if (txt !== undefined) e.textContent = clean(String(txt));
  return e;
}

const volts = (v) => (typeof v === "number" ? `${v.toFixed(2)} V` : "-");

// Each card is built once and then updated in place (a link rebuilt under the pointer would
// lose its click); nodes move only when the order changes.
const cardEls = new Map();  // team -> {a, fields...}

function cardFor(team) {
  let c = cardEls.get(team);
  if (c) return c;
  const a = el("a", "card");
  a.href = `/team/${team}`;
  a.dataset.team = String(team);
  const h = el("h3");
  c = { a, team: el("span", "team", `team ${team}`), mode: el("span", "mode"),
    main: el("span", "main"), backup: el("span", "backup muted"), chips: el("div", "chips"),
    gw: el("span", "gw"), link: el("span", "link"), rate: el("span", "rate"),
    age: el("span", "age"), spark: sparkline([]), trendKey: "" };
  h.append(c.team, c.mode);
  const v = el("div", "row volts");
  v.append(c.main, c.backup);
  const gw = el("div", "row muted");
  gw.append(c.gw, c.link);
  const rate = el("div", "row muted");
  rate.append(c.rate, c.age);
  a.append(h, v, c.spark, c.chips, gw, rate);
  cardEls.set(team, c);
  return c;
}

function renderOverview() {
  if (!OVERVIEW) return;
  // Live first, then stale, each by team: the server's rule, applied with this page's clock
  // too so a robot that stops greys and moves down between two updates.
  const cards = robots.slice().sort((a, b) => (cardStale(a) - cardStale(b)) || (a.team - b.team));
  const box = $("cards");
  $("no-robots").hidden = cards.length > 0;
  const now = serverNow();
  const teams = new Set(cards.map((r) => r.team));
  for (const [team, c] of cardEls) if (!teams.has(team)) { c.a.remove(); cardEls.delete(team); }
  cards.forEach((r, i) => {
    const c = cardFor(r.team);
    const stale = cardStale(r);
    c.a.dataset.state = stale ? "stale" : "live";
    c.mode.textContent = clean(String(r.mode));
    c.main.textContent = volts(r.main_volts);
    c.backup.textContent = `backup ${volts(r.backup_volts)}`;
    const chips = r.alarms.map((n) => clean(String(n)).toUpperCase()).join("|");
    if (c.chips.dataset.key !== chips) {
      c.chips.dataset.key = chips;
      c.chips.replaceChildren(...r.alarms.map((n) => el("span", "chip", String(n).toUpperCase())));
    }
    const trendKey = r.trend.join(",");
    if (trendKey !== c.trendKey) {
      const spark = sparkline(r.trend);
      c.spark.replaceWith(spark);
      c.spark = spark;
      c.trendKey = trendKey;
    }
    c.gw.textContent = clean(r.gateway === null ? "no gateway health" : String(r.gateway));
    c.link.textContent = clean(r.link + (r.source_state ? ` · ${r.source_state}` : ""));
    c.rate.textContent = stale ? "no frames" : `${r.rate_hz.toFixed(1)} frames/s`;
    c.age.textContent = `${(Math.max(0, now - r.last_ms) / 1000).toFixed(1)} s ago`;
    if (box.children[i] !== c.a) box.insertBefore(c.a, box.children[i] || null);
  });
  const live = cards.filter((r) => !cardStale(r)).length;
  const state = $("state");
  const s = cards.length === 0 ? "waiting" : live ? "live" : "stale";
  state.dataset.state = s;
  document.body.dataset.state = s;
  state.textContent = cards.length ? `${cards.length} robots, ${live} live` : serverStatus || "waiting for data";
}

// Redrawn only when the set of teams (or their staleness) changes: a link rebuilt under the
// pointer would lose its click.
let pickerKey = "";
function renderPicker() {
  const key = robots.map((r) => `${r.team}:${cardStale(r)}`).sort().join(",");
  if (key === pickerKey) return;
  pickerKey = key;
  $("pick-overview").setAttribute("aria-current", OVERVIEW ? "page" : "false");
  $("pick-teams").replaceChildren(...robots.slice().sort((a, b) => a.team - b.team).map((r) => {
    const a = el("a", cardStale(r) ? "pick stale" : "pick", String(r.team));
    a.href = `/team/${r.team}`;
    a.dataset.team = String(r.team);
    if (r.team === shownTeam && !OVERVIEW) a.setAttribute("aria-current", "page");
    return a;
  }));
}

// -- the replay timeline -----------------------------------------------------------------

let sliding = false;
function renderTimeline() {
  const g = OVERVIEW ? null : currentGateway();
  const r = g && g.health && g.health.replay;
  const box = $("timeline");
  box.hidden = !r || typeof r !== "object";
  if (box.hidden) return;
  box.dataset.gateway = g.name;
  text("tl-gateway", g.name);
  text("tl-state", r.state);
  $("tl-state").dataset.state = clean(String(r.state));
  text("tl-position", `${r.position} / ${r.length}`);
  const num = (v) => (typeof v === "number" ? v : 0);
  text("tl-offset", `${num(r.offset_s).toFixed(1)} s / ${num(r.duration_s).toFixed(1)} s`);
  text("tl-speed", `${num(r.speed)}x`);
  const slider = $("tl-slider");
  slider.max = String(Math.max(num(r.duration_s), 0.1));
  if (!sliding) slider.value = String(num(r.offset_s));
  const allowed = r.control !== false && g.alive;
  for (const b of box.querySelectorAll("button, select, input")) b.disabled = !allowed;
  if (r.control === false) text("tl-reply", "this gateway takes no commands (start it with --control)");
}

function command(cmd, arg) {
  const g = currentGateway();
  if (!g) return;
  text("tl-reply", `${cmd}...`);
  fetch("/control", {
    method: "POST", headers: { "Content-Type": "application/json" },
    body: JSON.stringify({ gateway: g.name, command: cmd, arg: arg === undefined ? null : arg }),
  }).then((r) => r.json().catch(() => ({ ok: false, error: `HTTP ${r.status}` })))
    .then((j) => text("tl-reply", j.ok ? `${cmd}: ${clean(String((j.reply && j.reply.message) || "done"))}` : `refused: ${clean(String(j.error))}`))
    .catch((e) => text("tl-reply", `failed: ${e}`));
}

function wireTimeline() {
  $("tl-pause").addEventListener("click", () => command("pause"));
  $("tl-resume").addEventListener("click", () => command("resume"));
  $("tl-step").addEventListener("click", () => command("step", 1));
  $("tl-speed-choice").addEventListener("change", (e) => command("speed", Number(e.target.value)));
  const slider = $("tl-slider");
  slider.addEventListener("input", () => { sliding = true; });
  slider.addEventListener("change", () => { sliding = false; command("seek", Number(slider.value)); });
  $("plot-add").addEventListener("click", () => addPlot($("plot-field").value));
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
      row.children[0].textContent = clean(key);
      row.dataset.key = key;
      $("named").appendChild(row);
      namedRows.set(key, row);
    }
    const shown = v.label !== null ? v.label
      : (typeof v.value === "number" && !Number.isInteger(v.value) ? v.value.toFixed(3) : String(v.value))
        + (v.unit ? ` ${v.unit}` : "");
    row.children[1].textContent = clean(shown);
    row.children[2].textContent = `raw ${v.raw}`;
  }
}

// Drawn when the server says it changed, not every frame: a button redrawn under the pointer
// would lose its click.
function renderConflict() {
  const box = $("conflict");
  box.hidden = !conflict;
  if (!conflict) return;
  const choice = $("conflict-choice");
  choice.replaceChildren();
  if (conflict.pinned !== null) {
    box.dataset.state = "pinned";
    text("conflict-text", `following gateway ${conflict.pinned} only` +
      (conflict.ignored ? `; ${conflict.ignored} messages from other sessions ignored` : ""));
    return;
  }
  box.dataset.state = "conflict";
  const names = conflict.gateways.length ? conflict.gateways.join(", ") : "names unknown";
  text("conflict-text", `${conflict.sessions} Zenoh sessions publish for team ${conflict.team} ` +
    `(${names}): their values mix on this page. Follow one:`);
  for (const name of conflict.gateways) {
    const b = document.createElement("button");
    b.textContent = clean(name);
    b.dataset.gateway = name;
    b.addEventListener("click", () => fetch("/follow", {
      method: "POST", headers: { "Content-Type": "application/json" },
      body: JSON.stringify({ gateway: name }),
    }));
    choice.appendChild(b);
  }
}

function render() {
  dirty = false;
  // Each part on its own: a message the page cannot draw leaves the rest of the page working.
  const parts = OVERVIEW ? [renderOverview, renderPicker]
    : [renderRc, renderOi, renderLink, renderNamed, drawPlots, renderTimeline, renderPicker];
  for (const part of parts) {
    try { part(); } catch (err) { console.error(err); }
  }
}

function schedule() { if (!dirty) { dirty = true; requestAnimationFrame(render); } }

function accept(msg) {
  if (msg && typeof msg.status === "string") { serverStatus = msg.status; checkStale(); return; }
  if (msg && "conflict" in msg) { conflict = msg.conflict; renderConflict(); return; }
  if (msg && msg.history && typeof msg.history === "object") { acceptHistory(msg.history); return; }
  if (!msg || typeof msg.frame !== "string") return;
  if (PAGE_TEAM !== null && msg.team !== PAGE_TEAM) return;
  if (latest.status && latest.status.team !== msg.team) {  // a new robot
    battery.length = 0;
    for (const p of plots) p.points.length = 0;
  }
  shownTeam = msg.team;
  const hadNamed = !!latest[msg.frame] && Array.isArray(latest[msg.frame].named);
  latest[msg.frame] = msg;
  if (!hadNamed && Array.isArray(msg.named)) fillFieldChoice();
  for (const p of plots) {
    if (p.kind !== msg.frame) continue;
    const v = valueAt(msg, p.path);
    if (v !== null) keep(p.points, msg.server_time_ms, v);
  }
  if (typeof msg.server_time_ms === "number") lastFrameMs = Math.max(lastFrameMs || 0, msg.server_time_ms);
  const lastKept = battery.length ? battery[battery.length - 1][0] : -Infinity;
  if (msg.frame === "status" && msg.server_time_ms - lastKept >= PLOT_STEP_MS) {
    battery.push([msg.server_time_ms, msg.main_battery_volts, msg.backup_battery_volts]);
    while (battery.length && msg.server_time_ms - battery[0][0] > PLOT_WINDOW_MS) battery.shift();
  }
  schedule();
}

// The gateway's history reached the server: the battery plot from it, the other plots again.
function acceptHistory(h) {
  if (h.team !== shownTeam) return;
  if (Array.isArray(h.battery)) { battery.length = 0; for (const p of h.battery) battery.push(p); }
  for (const p of plots) if (p.kind === h.kind) fetchSeries(p);
  schedule();
}

function checkStale() {
  if (OVERVIEW) { renderOverview(); renderPicker(); return; }
  const state = $("state");
  let s, label;
  if (lastFrameMs === null) { s = "waiting"; label = serverStatus || "waiting for data"; }
  else {
    const age = Math.max(0, serverNow() - lastFrameMs);
    text("age", `${(age / 1000).toFixed(1)} s ago`);
    if (age > STALE_MS) { s = "stale"; label = `STALE: no data for ${(age / 1000).toFixed(0)} s`; }
    else { s = "live"; label = "live"; }
  }
  state.dataset.state = s;
  document.body.dataset.state = s;
  state.textContent = label;
  const g = currentGateway();
  if (g && g.health) {
    const age = serverNow() - g.health_at_ms;
    text("gw-health-age", `${(age / 1000).toFixed(1)} s ago`);
    const old = !g.alive || age > HEALTH_STALE_MS;
    cls("gw-health-age", "bad", old);
    $("link").dataset.state = old ? "stale" : "live";
  }
}

function connect() {
  const es = new EventSource(OVERVIEW ? "/events?view=overview"
    : PAGE_TEAM !== null ? `/events?team=${PAGE_TEAM}` : "/events");
  es.addEventListener("snapshot", (e) => {
    const snap = JSON.parse(e.data);
    clockOffset = snap.server_time_ms - Date.now();
    if (typeof snap.stale_ms === "number") STALE_MS = snap.stale_ms;
    serverStatus = typeof snap.status === "string" ? snap.status : "";
    battery.length = 0;
    for (const p of snap.battery) battery.push(p);
    for (const k of Object.keys(latest)) delete latest[k];
    lastFrameMs = null;
    for (const msg of Object.values(snap.latest)) {
      latest[msg.frame] = msg;  // a frame already some time old counts from when it arrived
      lastFrameMs = Math.max(lastFrameMs || 0, msg.server_time_ms);
    }
    gateways = snap.gateways;
    robots = Array.isArray(snap.robots) ? snap.robots : [];
    if (snap.fields && typeof snap.fields === "object") fields = snap.fields;
    if (typeof snap.step_ms === "number") PLOT_STEP_MS = snap.step_ms;
    if (PAGE_TEAM === null && typeof snap.team === "number") shownTeam = snap.team;
    fillFieldChoice();
    for (const p of plots) { p.points.length = 0; fetchSeries(p); }
    conflict = snap.conflict || null;
    renderConflict();
    checkStale();
    schedule();
  });
  es.addEventListener("message", (e) => accept(JSON.parse(e.data)));
  es.addEventListener("gateways", (e) => { gateways = JSON.parse(e.data); schedule(); });
  es.addEventListener("robots", (e) => { robots = JSON.parse(e.data); schedule(); });
  // EventSource reconnects by itself; staleness shows meanwhile.
}

if (OVERVIEW) {
  document.body.classList.add("overview");
  $("overview-view").hidden = false;
  for (const id of ["team", "channel", "plots-view"]) $(id).hidden = true;
}
build();
wireTimeline();
connect();
setInterval(checkStale, 250);
