// swarmcover live view: draws /api/scene once, then every state the server sends on /api/stream.
// Coordinates are the mission frame's ENU metres: the SVG's x is east, its y is minus north
// (north up), so discs are drawn to scale. No outside scripts, fonts or tiles.
"use strict";

const SVGNS = "http://www.w3.org/2000/svg";
const STALE_UPDATE_S = 2.0;       // no state for this long: the page says it is not live
const COST_POINT_PERIOD_S = 1.0;  // cost history resolution kept by the page
const COST_POINTS = 900;

const view = { scene: null, span: 1, font: 1, vehicles: {}, colours: {}, history: {}, lastUpdate: 0,
               lastEventKey: "" };

function svg(tag, attrs, parent) {
  const node = document.createElementNS(SVGNS, tag);
  for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, v);
  if (parent) parent.appendChild(node);
  return node;
}

function points(ring) { return ring.map(([e, n]) => `${e},${-n}`).join(" "); }

function fmt(value, digits, unit) {
  return value === null || value === undefined ? "-" : `${value.toFixed(digits)}${unit || ""}`;
}

function niceLength(span) {  // a 1, 2 or 5 x 10^k metres scale bar of about a fifth of the area
  const raw = span / 5, p = Math.pow(10, Math.floor(Math.log10(raw)));
  return [1, 2, 5, 10].map((m) => m * p).reduce((a, b) => (Math.abs(b - raw) < Math.abs(a - raw) ? b : a));
}

function drawScene(scene) {
  view.scene = scene;
  document.getElementById("mission").textContent = scene.mission;
  const es = scene.area_enu_m.map((p) => p[0]), ns = scene.area_enu_m.map((p) => p[1]);
  const minE = Math.min(...es), maxE = Math.max(...es), minN = Math.min(...ns), maxN = Math.max(...ns);
  const span = Math.max(maxE - minE, maxN - minN, 1), pad = 0.08 * span;
  view.span = span;
  view.font = span / 45;
  const map = document.getElementById("map");
  map.setAttribute("viewBox", `${minE - pad} ${-maxN - pad} ${maxE - minE + 2 * pad} ${maxN - minN + 2 * pad}`);
  svg("polygon", { class: "area", points: points(scene.area_enu_m) }, document.getElementById("area"));
  const zones = document.getElementById("zones");
  for (const z of scene.zones_enu_m) svg("polygon", { class: "zone", points: points(z) }, zones);
  // scale bar under the area's lower left corner, north arrow at its upper left
  const overlay = document.getElementById("overlay");
  const len = niceLength(span), y = -minN + 0.55 * pad;
  const bar = svg("g", { class: "scale", id: "scalebar", "data-length-m": len }, overlay);
  svg("line", { x1: minE, y1: y, x2: minE + len, y2: y }, bar);
  svg("line", { x1: minE, y1: y - 0.15 * pad, x2: minE, y2: y + 0.15 * pad }, bar);
  svg("line", { x1: minE + len, y1: y - 0.15 * pad, x2: minE + len, y2: y + 0.15 * pad }, bar);
  svg("text", { x: minE + len + 0.2 * pad, y: y + 0.35 * view.font, "font-size": view.font }, bar).textContent = `${len} m`;
  const north = svg("g", { class: "north" }, overlay);
  svg("text", { x: minE - 0.6 * pad, y: -maxN - 0.2 * pad, "font-size": 1.3 * view.font,
                "font-weight": "bold" }, north).textContent = "N \u2191";
  const layer = document.getElementById("vehicles");
  for (const s of scene.swarms) {
    view.colours[s.name] = s.colour;
    view.history[s.name] = [];
    for (const name of s.vehicles) {
      const g = svg("g", { class: "vehicle", "data-vehicle": name, "data-swarm": s.name, "data-drawn": "false",
                           display: "none" }, layer);
      svg("circle", { class: "ring", r: 1.6 * s.radius_m }, g);
      svg("circle", { class: "disc", r: s.radius_m, fill: s.colour }, g);
      svg("text", { class: "id", "text-anchor": "middle", y: -(s.radius_m + 0.3 * view.font),
                    "font-size": view.font }, g).textContent = name;
      svg("text", { class: "detail", "text-anchor": "middle", y: s.radius_m + 1.0 * view.font,
                    "font-size": 0.65 * view.font }, g);
      svg("title", {}, g);
      view.vehicles[name] = g;
    }
  }
}

function drawVehicles(state) {
  for (const v of state.vehicles) {
    const g = view.vehicles[v.name];
    if (!g) continue;
    g.classList.toggle("stale", v.stale);
    g.dataset.stale = String(v.stale);
    g.dataset.state = v.state;
    g.dataset.mode = v.mode;
    g.dataset.armed = String(v.armed);
    g.dataset.linkAgeS = v.link_age_s === null ? "" : v.link_age_s.toFixed(2);
    if (v.pos_enu_m === null) {
      g.setAttribute("display", "none");
      g.dataset.drawn = "false";
      continue;
    }
    const [e, n] = v.pos_enu_m;
    g.setAttribute("display", "inline");
    g.setAttribute("transform", `translate(${e},${-n})`);
    g.dataset.drawn = "true";
    g.dataset.e = e.toFixed(3);
    g.dataset.n = n.toFixed(3);
    const armed = v.armed ? "armed" : "disarmed";
    const age = v.link_age_s === null ? "no link" : `${v.link_age_s.toFixed(1)} s`;
    g.querySelector("text.detail").textContent = v.stale ? `STALE ${age}` : `${v.mode} \u00b7 ${armed} \u00b7 ${age}`;
    g.querySelector("title").textContent = `${v.name} (${v.swarm}): ${v.state}, ${v.mode}, ${armed}, link ${age}, ` +
      `E ${e.toFixed(1)} m N ${n.toFixed(1)} m`;
  }
}

function drawCells(state) {
  const cells = document.getElementById("cells"), targets = document.getElementById("targets");
  cells.replaceChildren();
  targets.replaceChildren();
  const pos = Object.fromEntries(state.vehicles.filter((v) => v.pos_enu_m).map((v) => [v.name, v.pos_enu_m]));
  for (const s of state.swarms) {
    const colour = view.colours[s.name] || "#333";
    s.cells_enu_m.forEach((ring, k) => {
      if (ring.length >= 3) {
        svg("polygon", { class: "cell", points: points(ring), fill: colour, stroke: colour,
                         "data-swarm": s.name, "data-vehicle": s.cell_vehicles[k] || "" }, cells);
      }
    });
    const arm = 0.5 * view.font;
    s.targets_enu_m.forEach(([e, n], k) => {
      const from = pos[s.cell_vehicles[k]];
      if (from) svg("line", { class: "target-line", x1: from[0], y1: -from[1], x2: e, y2: -n, stroke: colour }, targets);
      const t = svg("g", { class: "target", stroke: colour, "data-vehicle": s.cell_vehicles[k] || "" }, targets);
      svg("line", { x1: e - arm, y1: -n, x2: e + arm, y2: -n }, t);
      svg("line", { x1: e, y1: -n - arm, x2: e, y2: -n + arm }, t);
    });
  }
}

function drawPair(state) {
  const layer = document.getElementById("pair"), box = document.getElementById("clearance");
  layer.replaceChildren();
  if (!state.closest_pair || state.min_clearance_m === null) {
    box.textContent = "closest pair: -";
    return;
  }
  const [a, b] = state.closest_pair;
  const va = state.vehicles.find((v) => v.name === a), vb = state.vehicles.find((v) => v.name === b);
  box.innerHTML = "";
  box.append(`closest pair ${a} \u2013 ${b}: clearance `);
  const strong = document.createElement("strong");
  strong.id = "min-clearance";
  strong.textContent = `${state.min_clearance_m.toFixed(2)} m`;
  box.append(strong);
  box.append(" (disc to disc, telemetry)");
  const g = svg("g", { class: "pair" }, layer);
  const [ea, na] = va.pos_enu_m, [eb, nb] = vb.pos_enu_m;
  svg("line", { x1: ea, y1: -na, x2: eb, y2: -nb }, g);
  svg("text", { x: (ea + eb) / 2 + 0.3 * view.font, y: -(na + nb) / 2, "font-size": 0.8 * view.font }, g)
    .textContent = `${state.min_clearance_m.toFixed(2)} m`;
}

function sparkline(history) {
  const box = svg("svg", { class: "spark", viewBox: "0 0 300 54", preserveAspectRatio: "none" });
  if (history.length < 2) return box;
  const t0 = history[0][0], t1 = history[history.length - 1][0];
  const cs = history.map((p) => p[1]), lo = Math.min(...cs), hi = Math.max(...cs);
  const pts = history.map(([t, c]) => `${(300 * (t - t0)) / Math.max(t1 - t0, 1e-9)},${50 - (46 * (c - lo)) / Math.max(hi - lo, 1e-9)}`);
  svg("polyline", { points: pts.join(" "), fill: "none", stroke: "#37474f", "stroke-width": "1.5" }, box);
  return box;
}

function drawSwarms(state) {
  const root = document.getElementById("swarms");
  root.replaceChildren();
  for (const s of state.swarms) {
    const hist = view.history[s.name] || (view.history[s.name] = []);
    if (s.cost !== null && (!hist.length || state.t_s - hist[hist.length - 1][0] >= COST_POINT_PERIOD_S)) {
      hist.push([state.t_s, s.cost]);
      if (hist.length > COST_POINTS) hist.shift();
    }
    const box = document.createElement("div");
    box.className = "box swarm";
    box.dataset.swarm = s.name;
    box.dataset.converged = String(s.converged);
    const title = document.createElement("h4");
    title.innerHTML = `<span class="swatch" style="background:${s.colour}"></span>`;
    title.append(`${s.name}: ${s.phase}`);
    const conv = document.createElement("div");
    if (s.converged) {
      conv.className = "converged";
      conv.textContent = "converged";
    } else {
      conv.textContent = s.calm_s === null ? "not converged (moving)" :
        `not converged: calm ${s.calm_s.toFixed(1)} of ${fmt(s.converge_hold_s, 0, " s")}`;
    }
    const figures = document.createElement("div");
    figures.textContent = `coverage cost ${s.cost === null ? "-" : s.cost.toPrecision(5)}, ${s.steps} steps, ` +
      `own clearance ${fmt(s.min_clearance_m, 2, " m")}`;
    box.append(title, conv, figures, sparkline(hist));
    root.append(box);
  }
}

function drawTable(state) {
  const body = document.querySelector("#table tbody");
  body.replaceChildren();
  for (const v of state.vehicles) {
    const row = document.createElement("tr");
    row.className = v.stale ? "stale" : "";
    row.dataset.vehicle = v.name;
    const age = v.link_age_s === null ? "-" : `${v.link_age_s.toFixed(1)} s`;
    const state = v.stale && v.state !== "stale" ? `${v.state} (link silent)` : v.state;
    const mode = v.stale && v.pos_enu_m ? `${v.mode} (last heard)` : v.mode;
    for (const text of [v.name, state, mode, v.armed ? "yes" : "no", age]) {
      const cell = document.createElement("td");
      cell.textContent = text;
      row.append(cell);
    }
    body.append(row);
  }
}

function drawEvents(state) {
  const last = state.events[state.events.length - 1];
  const key = last ? `${last.t_s}|${last.text}|${state.events.length}` : "";
  if (key === view.lastEventKey) return;
  view.lastEventKey = key;
  const list = document.getElementById("events");
  list.replaceChildren();
  for (const e of state.events.slice().reverse()) {
    const item = document.createElement("li");
    item.className = e.level;
    item.textContent = `${e.t_s.toFixed(1)} s  ${e.text}`;
    list.append(item);
  }
}

function render(state) {
  view.lastUpdate = performance.now();
  document.body.dataset.seq = String(state.seq);
  document.getElementById("clock").textContent = `t = ${state.t_s.toFixed(1)} s`;
  drawCells(state);
  drawVehicles(state);
  drawPair(state);
  drawSwarms(state);
  drawTable(state);
  drawEvents(state);
}

function setLink(up, text) {
  const link = document.getElementById("link");
  link.className = up ? "up" : "down";
  link.textContent = text;
}

async function start() {
  view.scene = await (await fetch("api/scene")).json();
  drawScene(view.scene);
  try {
    const h = await (await fetch("api/history")).json();
    for (const [name, pts] of Object.entries(h.cost)) view.history[name] = pts;
  } catch (err) { /* the history is a nicety: the stream fills it from now on */ }
  render(await (await fetch("api/state")).json());
  const stream = new EventSource("api/stream");
  stream.addEventListener("state", (ev) => { render(JSON.parse(ev.data)); setLink(true, "live"); });
  stream.onerror = () => setLink(false, "disconnected: reconnecting...");
  setInterval(() => {
    const quiet_s = (performance.now() - view.lastUpdate) / 1000;
    if (view.lastUpdate && quiet_s > STALE_UPDATE_S) setLink(false, `no update for ${quiet_s.toFixed(0)} s`);
  }, 500);
}

start().catch((err) => setLink(false, `error: ${err}`));
