// The live view's page: one WebSocket to the view, a fleet list, and the selected robot's detail.
"use strict";

const MODALITIES = ["distance", "emotion", "touch", "speech"];
const PALETTE = ["#2f6fd6", "#d9480f", "#2e9d57", "#9c36b5", "#d99a00", "#0c8599", "#c2255c", "#5c940d", "#495057"];
const STATUSES = ["trouble", "down", "acting", "ok", "unknown"];
const DENSE = 16;  // robots beyond which the list becomes tiles

const $ = (sel) => document.querySelector(sel);
const el = (tag, cls, text) => {
  const node = document.createElement(tag);
  if (cls) node.className = cls;
  if (text !== undefined) node.textContent = text;
  return node;
};
// A service's zenoh id in short form (as the view's owners.short_id gives it).
const SHORT_ID = 8;
const short = (id) => (id ? id.slice(0, SHORT_ID) : "");
const fmt = (x, digits = 3) => (x === null || x === undefined ? "–" : Number(x).toFixed(digits));

// Measurements a test or benchmark can read: when each turn reached the DOM.
window.pepperView = { applied: [], events: 0, resets: 0 };

let historyLength = 50;
let socket = null;
let selected = decodeURIComponent(location.hash.slice(1)) || null;
const fleet = new Map();         // robot id -> summary
const chips = new Map();         // robot id -> <li>
let detail = null;               // the selected robot's state

function newDetail(robot) {
  return { robot, turns: [], commands: new Map(), statuses: new Map(), charts: new Map(), rows: new Map(), chartsDue: false };
}

// --- the link -------------------------------------------------------------------

function connect() {
  const scheme = location.protocol === "https:" ? "wss" : "ws";
  socket = new WebSocket(`${scheme}://${location.host}/ws`);
  socket.onopen = () => {
    $("#connection").textContent = "live";
    $("#connection").className = "conn-up";
    if (selected) select(selected, true);
  };
  socket.onclose = () => {
    $("#connection").textContent = "disconnected: retrying";
    $("#connection").className = "conn-down";
    setTimeout(connect, 1000);
  };
  socket.onmessage = (message) => {
    const data = JSON.parse(message.data);
    if (data.type === "hello") historyLength = data.history;
    else if (data.type === "fleet") onFleet(data);
    else if (data.type === "detail") onDetail(data);
    else if (data.type === "error") console.warn(`the view: ${data.error}`);
  };
}

function select(robot, force = false) {
  if (robot === selected && !force && detail) return;
  selected = robot;
  window.history.replaceState(null, "", `#${encodeURIComponent(robot)}`);
  for (const [id, li] of chips) li.classList.toggle("selected", id === robot);
  if (socket && socket.readyState === WebSocket.OPEN) socket.send(JSON.stringify({ select: robot }));
}

// --- the fleet list -----------------------------------------------------------------

function onFleet(data) {
  for (const summary of data.robots) {
    fleet.set(summary.robot, summary);
    renderChip(summary);
  }
  if (!selected && fleet.size) select([...fleet.keys()].sort()[0]);
  $("#no-robots").hidden = fleet.size > 0;
  // A fleet: compact tiles (colour and id; the rest in the tooltip) instead of lines.
  $("#robots").classList.toggle("dense", fleet.size > DENSE);
  const counts = Object.fromEntries(STATUSES.map((s) => [s, 0]));
  for (const s of fleet.values()) counts[s.status] += 1;
  const box = $("#fleet-counts");
  box.replaceChildren(...STATUSES.filter((s) => counts[s]).map((s) => {
    const span = el("span", "count", `${counts[s]} ${s}`);
    span.style.setProperty("--c", `var(--${s})`);
    return span;
  }));
  renderServices(data.services || []);
  const c = data.counters;
  $("#view-counters").textContent = `view: ${c.messages} messages, ${c.undecodable} undecodable, ${c.unexpected_keys} on unexpected keys`
    + (c.dropped ? `, ${c.dropped} dropped (the view fell behind)` : "")
    + (c.oversized ? `, ${c.oversized} refused as too large` : "")
    + (c.robots_refused ? `, ${c.robots_refused} for robots beyond its cap` : "")
    + (c.services_refused ? `, ${c.services_refused} sharing services beyond its cap` : "");
  applyFilter();
}

// The services serving the robots: each one's short id and how many of the robots it serves.
function renderServices(services) {
  const list = $("#services");
  list.replaceChildren(...services.map((s) => {
    const li = el("li", "service" + (s.shared ? " shared" : ""));
    li.dataset.service = s.service;
    li.dataset.robots = String(s.robots);
    li.title = `${s.service}: serves ${s.robots} of the robots shown` + (s.shared ? " (shares the robots)" : "");
    li.append(el("span", "id", s.short), " ", el("span", "count", `${s.robots} robot${s.robots === 1 ? "" : "s"}`));
    return li;
  }));
  list.hidden = services.length === 0;
}

function renderChip(s) {
  let li = chips.get(s.robot);
  if (!li) {
    li = el("li");
    li.dataset.robot = s.robot;
    li.append(el("span", "dot"), el("span", "id", s.robot), el("span", "what"), el("span", "drops"), el("span", "owner"));
    li.onclick = () => select(s.robot);
    chips.set(s.robot, li);
    const list = $("#robots");
    const after = [...list.children].find((other) => other.dataset.robot > s.robot);
    list.insertBefore(li, after || null);
    li.classList.toggle("selected", s.robot === selected);
  }
  li.className = `s-${s.status}` + (s.robot === selected ? " selected" : "");
  li.dataset.status = s.status;
  const what = s.turn === null ? "no turn yet" : `turn ${s.turn}` + (s.action ? ` · ${s.action}` : "") + (s.last_status ? ` · ${s.last_status}` : "");
  li.title = `${s.robot}: ${s.status}; ${what}; service ${alive(s.service)}, bridge ${alive(s.bridge)}`
    + (s.owner ? `; served by ${s.owner}` : "") + (s.drops ? `; ${s.drops} dropped` : "");
  li.children[2].textContent = what;
  li.children[3].textContent = s.drops ? `${s.drops} dropped` : "";
  li.children[4].textContent = short(s.owner);
  li.dataset.owner = s.owner || "";
}

const alive = (flag) => (flag === null ? "not seen" : flag ? "up" : "gone");

function applyFilter() {
  const text = $("#filter").value.trim().toLowerCase();
  const status = $("#status-filter").value;
  for (const [id, li] of chips) {
    const s = fleet.get(id);
    li.hidden = (text && !id.toLowerCase().includes(text)) || (status && s.status !== status);
  }
}

// --- one robot -------------------------------------------------------------------------

function onDetail(data) {
  if (data.robot !== selected) return;
  if (data.reset || !detail || detail.robot !== data.robot) {
    window.pepperView.resets += 1;
    if (detail) for (const chart of detail.charts.values()) chart.plot.destroy();
    detail = newDetail(data.robot);
    $("#strata").replaceChildren();
    $("#turns tbody").replaceChildren();
    $("#decision").replaceChildren(el("span", "muted", "no turn yet"));
    $("#evidence").replaceChildren();
    $("#robot").hidden = false;
    $("#robot-name").textContent = data.robot;
  }
  let lastTurn = null;
  for (const event of data.events) {
    window.pepperView.events += 1;
    if (event.kind === "turn") { applyTurn(event); lastTurn = event; }
    else if (event.kind === "command") detail.commands.set(event.id, event);
    else if (event.kind === "status") applyStatus(event);
  }
  if (data.state) renderState(data.state);
  if (lastTurn) {
    renderCurrent(lastTurn);
    scheduleCharts();
  }
  const now = Date.now();
  for (const event of data.events) {
    if (event.kind === "turn") window.pepperView.applied.push({ robot: data.robot, turn: event.turn, stamp: event.stamp, at: now });
  }
  if (window.pepperView.applied.length > 5000) window.pepperView.applied.splice(0, 2500);
}

function renderState(state) {
  for (const who of ["service", "bridge"]) {
    const badge = $(`#alive-${who}`);
    badge.textContent = `${who} ${alive(state[who])}`;
    badge.className = "badge" + (state[who] === true ? " up" : state[who] === false ? " gone" : "");
    badge.dataset.alive = String(state[who]);
  }
  renderOwner(state);
  renderHearing(state.hearing);
  const health = $("#health");
  const names = Object.keys(state.health || {});
  if (!names.length) {
    health.textContent = "no health report on the bus (drop counters appear here when the service publishes them)";
    return;
  }
  health.replaceChildren(el("span", "", "health: "));
  for (const name of names.sort()) {
    const item = el("span", "counter");
    item.dataset.counter = name;
    item.append(`${name} `, el("b", "", String(state.health[name])), "   ");
    health.append(item);
  }
}

// Who serves the robot: from the sharing services' tokens, or else its last command's sender;
// during a hand-over, the service finishing its turn, and the one it hands the robot to.
function renderOwner(state) {
  const badge = $("#owner");
  const next = state.handing_over;
  badge.textContent = (state.owner ? `served by ${short(state.owner)}` : "served by ?") + (next ? ` → ${short(next)}` : "");
  badge.className = "badge owner" + (state.owner ? " up" : "");
  badge.dataset.owner = state.owner || "";
  badge.dataset.handingOver = next || "";
  badge.title = state.owner
    ? `${state.owner}, ` + (state.owner_from === "shared" ? "by the services sharing the robots" : "the sender of its last command")
      + (next ? `; finishing its turn, then handing the robot over to ${next}` : "")
    : "no service known to serve this robot";
  const sender = $("#commanded-by");
  const other = state.commanded_by && state.commanded_by !== state.owner;
  sender.textContent = other ? `last command from ${short(state.commanded_by)}` : "";
  sender.title = other ? state.commanded_by : "";
  sender.dataset.service = state.commanded_by || "";
}

// What the bridge says the robot can hear (pepper/{robot}/state/bridge): one line, warning colours.
function renderHearing(h) {
  const line = $("#hearing");
  if (!h) {
    line.textContent = "bridge: no report on the bus (an older bridge, or none yet)";
    line.className = "";
    line.dataset.asr = "";
    return;
  }
  const parts = [`recogniser ${h.asr || "unknown"}` + (h.reason ? ` (${h.reason})` : ""), `${h.words || 0} phrases`];
  const missing = h.missing_intents || [];
  if (missing.length) parts.push(`no phrase for ${missing.join(", ")}`);
  parts.push(h.catalogue ? `catalogue ${h.catalogue}` : "shipped defaults (no catalogue from the service)");
  const refused = Object.entries(h.refused || {});
  if (refused.length) parts.push(`refused: ${refused.map(([name, why]) => `${name} (${why})`).join("; ")}`);
  line.textContent = "bridge: " + parts.join(" · ");
  line.className = h.asr === "deaf" ? "deaf" : missing.length || refused.length ? "missing" : "";
  line.dataset.asr = h.asr || "unknown";
}

function applyTurn(event) {
  detail.turns.push(event);
  if (detail.turns.length > historyLength) detail.turns.shift();
  const row = el("tr");
  row.dataset.turn = event.turn;
  row.dataset.action = event.action || "";
  row.append(
    el("td", "num", String(event.turn)),
    el("td", "", evidenceText(event.evidence)),
    el("td", "action", event.action || "(none)"),
    el("td", "num", fmt(event.value)),
    el("td", "command"),
  );
  const body = $("#turns tbody");
  body.prepend(row);
  while (body.children.length > historyLength) body.lastChild.remove();
  if (event.command) {
    detail.rows.set(event.command, row);
    renderStatuses(row.lastChild, event.command);
  }
}

function applyStatus(event) {
  const trail = detail.statuses.get(event.id) || [];
  trail.push(event);
  detail.statuses.set(event.id, trail);
  const row = detail.rows.get(event.id);
  if (row) renderStatuses(row.lastChild, event.id);
  const current = detail.turns[detail.turns.length - 1];
  if (current && current.command === event.id) renderStatuses($("#decision .statuses"), event.id);
}

function renderStatuses(cell, id) {
  if (!cell) return;
  const trail = detail.statuses.get(id) || [];
  cell.dataset.statuses = trail.map((s) => s.status).join(" ");
  cell.replaceChildren(...(trail.length ? trail : [{ status: "sent" }]).map((s) => {
    const span = el("span", `status st-${s.status}`, s.status);
    if (s.reason) span.title = s.reason;
    return span;
  }));
}

function evidenceText(evidence) {
  const parts = Object.entries(evidence || {}).map(([m, v]) => `${m}=${typeof v === "string" ? v : softTop(v)}`);
  return parts.join(" + ") || "(none)";
}

function softTop(dist) {
  const [name, p] = Object.entries(dist).sort((a, b) => b[1] - a[1])[0] || ["?", 0];
  return `${name} ${fmt(p, 2)}`;
}

function renderCurrent(turn) {
  $("#turn-number").textContent = `turn ${turn.turn}`;
  // Decision: the action, its value, and the acting stratum's runner-up.
  const box = $("#decision");
  box.replaceChildren();
  const acting = turn.strata.find((s) => s.name === turn.stratum);
  const head = el("div");
  head.append(el("span", "action", turn.action || "no action"));
  if (turn.value !== null && turn.value !== undefined) head.append(el("span", "value", `value ${fmt(turn.value)}`));
  box.append(head);
  if (turn.stratum) box.append(el("div", "line muted", `chosen by stratum ${turn.stratum}`));
  const runner = el("div", "line runner-up");
  if (acting && acting.runner_up) runner.textContent = `runner-up: ${acting.runner_up} (${fmt(acting.runner_up_value)}), margin ${fmt(turn.value - acting.runner_up_value)}`;
  else runner.textContent = "runner-up: –";
  box.append(runner);
  const others = turn.strata.filter((s) => s.name !== turn.stratum && s.action);
  if (others.length) box.append(el("div", "line muted small", "other strata would: " + others.map((s) => `${s.action} (${fmt(s.value)}) in ${s.name}`).join(", ")));
  const statuses = el("div", "line statuses");
  box.append(statuses);
  if (turn.command) renderStatuses(statuses, turn.command);
  else statuses.append(el("span", "muted", turn.action ? "no command sent" : ""));
  // Evidence per modality, hard or soft.
  const evidence = $("#evidence");
  evidence.replaceChildren();
  const seen = new Set([...MODALITIES, ...Object.keys(turn.evidence || {})]);
  for (const m of seen) {
    const v = (turn.evidence || {})[m];
    const line = el("div", "modality" + (v === undefined ? " none" : ""));
    line.dataset.modality = m;
    line.append(el("span", "name", m));
    if (v === undefined) line.append(el("span", "hard", "–"));
    else if (typeof v === "string") line.append(el("span", "hard", v));
    else {
      const soft = el("div", "soft-list");
      for (const [name, p] of Object.entries(v).sort((a, b) => b[1] - a[1])) soft.append(barRow(name, p, "#868e96", "soft"));
      line.append(soft);
    }
    evidence.append(line);
  }
  // One block per active stratum: bars now, chart over the last turns.
  const active = new Set(turn.strata.map((s) => s.name));
  for (const block of [...$("#strata").children]) if (!active.has(block.dataset.stratum)) block.remove();
  for (const [name, chart] of detail.charts) if (!active.has(name)) { chart.plot.destroy(); detail.charts.delete(name); }
  turn.strata.forEach((s, index) => {
    let block = $(`#strata [data-stratum="${CSS.escape(s.name)}"]`);
    if (!block) {
      block = el("div", "stratum");
      block.dataset.stratum = s.name;
      block.append(el("div", "bars"), el("div", "chart"));
      const strata = $("#strata");
      strata.insertBefore(block, strata.children[index] || null);
    }
    const bars = block.firstChild;
    const title = el("h4", "", s.name);
    title.append(el("span", "muted", s.updated ? "  updated this turn" : "  no evidence this turn"));
    if (s.impossible) title.append(el("span", "muted", "  (evidence impossible: kept the prediction)"));
    const rows = Object.entries(s.belief).map(([state, p], i) => barRow(state, p, PALETTE[i % PALETTE.length], "belief"));
    bars.replaceChildren(title, ...rows);
  });
}

function barRow(name, p, colour, kind) {
  const row = el("div", kind === "soft" ? "soft" : "bar-row");
  row.dataset.state = name;
  row.dataset.p = String(p);
  const track = el("div", "bar-track");
  const bar = el("div", "bar");
  bar.style.background = colour;
  bar.style.width = `${Math.max(0, Math.min(1, p)) * 100}%`;
  track.append(bar);
  row.append(el("span", "", name), track, el("span", "num", fmt(p, kind === "soft" ? 2 : 3)));
  return row;
}

// Charts are redrawn once per frame at most, however many turns arrive.
function scheduleCharts() {
  if (detail.chartsDue) return;
  detail.chartsDue = true;
  requestAnimationFrame(() => { if (detail) { detail.chartsDue = false; drawCharts(); } });
}

function drawCharts() {
  const latest = detail.turns[detail.turns.length - 1];
  if (!latest) return;
  for (const s of latest.strata) {
    const block = $(`#strata [data-stratum="${CSS.escape(s.name)}"]`);
    if (!block) continue;
    const states = Object.keys(s.belief);
    const turns = detail.turns.filter((t) => t.strata.some((x) => x.name === s.name));
    const data = [turns.map((t) => t.turn)];
    for (const state of states) data.push(turns.map((t) => { const x = t.strata.find((y) => y.name === s.name); return x ? x.belief[state] : null; }));
    let chart = detail.charts.get(s.name);
    const width = Math.max(240, block.lastChild.clientWidth || 400);
    if (!chart || chart.width !== width) {
      if (chart) chart.plot.destroy();
      block.lastChild.replaceChildren();
      const opts = {
        width, height: 150, legend: { show: true, live: false },
        cursor: { show: false },
        scales: { x: { time: false }, y: { range: [0, 1] } },
        axes: [{ label: "turn", size: 30, labelSize: 14, incrs: [1, 2, 5, 10, 20, 50, 100] }, { size: 40 }],
        series: [{ label: "turn" }, ...states.map((state, i) => ({ label: state, stroke: PALETTE[i % PALETTE.length], width: 2, points: { size: 5 } }))],
      };
      chart = { plot: new uPlot(opts, data, block.lastChild), width };
      detail.charts.set(s.name, chart);
    } else {
      chart.plot.setData(data);
    }
  }
}

window.addEventListener("resize", () => detail && scheduleCharts());
$("#filter").addEventListener("input", applyFilter);
$("#status-filter").addEventListener("change", applyFilter);
connect();
