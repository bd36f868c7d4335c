// The dispatcher's page, served as a file: the page's Content-Security-Policy allows no inline script,
// and every text from the service goes in as textContent (never markup), so an id a feed carries is shown, not run.
// One route at a time (chosen from the list): the page asks for that route's board only, whatever the fleet.
"use strict";
const SVG = "http://www.w3.org/2000/svg";
const params = new URLSearchParams(location.search);
const interval = Number(params.get("interval_ms") || 1000);
const MAP_W = 460, MAP_H = 400, PAD = 34;
const TS_W = 560, TS_H = 400, TS_L = 56, TS_B = 28;
const COLOURS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#7f7f7f",
                 "#bcbd22", "#17becf"];
let chosen = params.get("route");

function el(name, attrs, text) {
  const e = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}
function fmt(x, d) { return x === null || x === undefined ? "-" : Number(x).toFixed(d); }

// The shape's lat/lon on the map: equirectangular around its middle, fitted to the box, north up.
function projector(shape) {
  const lat0 = (Math.min(...shape.lat) + Math.max(...shape.lat)) / 2;
  const k = Math.cos(lat0 * Math.PI / 180);
  const xs = shape.lon.map(v => v * k), ys = shape.lat;
  const x0 = Math.min(...xs), x1 = Math.max(...xs), y0 = Math.min(...ys), y1 = Math.max(...ys);
  const s = Math.min((MAP_W - 2 * PAD) / Math.max(x1 - x0, 1e-9), (MAP_H - 2 * PAD) / Math.max(y1 - y0, 1e-9));
  const ox = (MAP_W - s * (x1 - x0)) / 2, oy = (MAP_H - s * (y1 - y0)) / 2;
  return (lat, lon) => [ox + s * (lon * k - x0), MAP_H - (oy + s * (lat - y0))];
}

function drawMap(b) {
  const at = projector(b.shape);
  const svg = el("svg", {width: MAP_W, height: MAP_H, id: "mapsvg", "aria-label": "route " + b.route});
  const pts = b.shape.lat.map((lat, i) => at(lat, b.shape.lon[i]).map(v => v.toFixed(1)).join(","));
  svg.appendChild(el("polyline", {points: pts.join(" "), class: "shape"}));
  svg.appendChild(el("text", {x: 8, y: 16, class: "buslabel"}, String(b.route)));
  for (const s of b.stops) {
    const [x, y] = at(s.lat, s.lon);
    svg.appendChild(el("rect", {x: x - 5, y: y - 5, width: 10, height: 10, class: "stop"}));
    svg.lastChild.appendChild(el("title", {}, String(s.name)));
    const left = x > MAP_W / 2;  // the label on the inner side, so it stays in the box
    svg.appendChild(el("text", {x: left ? x - 8 : x + 8, y: y - 8, class: "queue", "text-anchor": left ? "end" : "start"},
                       s.expected_waiting + " waiting"));
  }
  for (const v of b.vehicles) {
    const [x, y] = at(v.lat, v.lon);
    const cls = "bus" + (v.stale ? " stale" : "") + (v.action === "hold" ? " hold" : "") + (v.bunched ? " bunched" : "");
    const dot = el("circle", {cx: x.toFixed(1), cy: y.toFixed(1), r: 8, class: cls, "data-vehicle": v.vehicle_id});
    dot.appendChild(el("title", {}, v.vehicle_id + (v.stale ? " (stale)" : "") + (v.bunched ? " (bunched)" : "")));
    svg.appendChild(dot);
    svg.appendChild(el("text", {x: x - 3, y: y + 4, class: "buslabel"}, String(v.bus)));
  }
  return svg;
}

// Position along the route against time, the last hour; a bus's line breaks where it passes the depot.
function drawTimeSpace(b) {
  const svg = el("svg", {width: TS_W, height: TS_H, id: "timespacesvg", "aria-label": "time-space diagram"});
  const t0 = b.history.from_t_s, t1 = b.t_s, L = b.loop_length_m;
  const X = t => TS_L + (TS_W - TS_L - 10) * (t - t0) / Math.max(t1 - t0, 1);
  const Y = p => TS_H - TS_B - (TS_H - TS_B - 10) * p / L;
  for (const s of b.stops) {
    svg.appendChild(el("line", {x1: TS_L, x2: TS_W - 10, y1: Y(s.position_m), y2: Y(s.position_m), class: "stopline"}));
    svg.appendChild(el("text", {x: 4, y: Y(s.position_m) + 3, class: "axis"}, String(s.name).slice(0, 9)));
  }
  for (const m of [60, 45, 30, 15, 0]) {
    svg.appendChild(el("text", {x: X(t1 - 60 * m) - 8, y: TS_H - 10, class: "axis"}, m ? "-" + m + " min" : "now"));
  }
  let drawn = 0;
  for (const h of b.history.buses) {
    let run = [];
    const flush = () => {
      if (run.length > 1) {
        svg.appendChild(el("polyline", {points: run.join(" "), class: "trail", "data-vehicle": h.vehicle_id,
                                        stroke: COLOURS[h.bus % COLOURS.length]}));
        drawn++;
      }
      run = [];
    };
    let prev = null, prevT = null;
    for (const [t, p] of h.points) {  // a wrap past the depot, or a gap in the reports, starts a new line
      if (prev !== null && (p < prev - L / 2 || t - prevT > 5 * b.history.step_s)) flush();
      run.push(X(t).toFixed(1) + "," + Y(p).toFixed(1));
      prev = p;
      prevT = t;
    }
    flush();
    const last = h.points[h.points.length - 1];
    if (last) {
      svg.appendChild(el("text", {x: Math.min(X(last[0]) + 3, TS_W - 12), y: Y(last[1]) - 3, class: "axis",
                                  fill: COLOURS[h.bus % COLOURS.length]}, String(h.bus)));
    }
  }
  svg.appendChild(el("text", {x: TS_L, y: 10, class: "axis"}, "position along the route, the last hour (bus numbers at the right)"));
  svg.dataset.lines = String(drawn);
  return svg;
}

function drawTable(b) {
  const table = document.createElement("table");
  table.id = "board";
  const head = table.createTHead().insertRow();
  for (const h of ["vehicle", "bus", "trip", "advice", "m/s", "next stop", "expected arrival (s)", "late (s)",
                   "headway ahead (s)", "headway behind (s)", "", "report age (s)", ""]) {
    const th = document.createElement("th");
    th.textContent = h;
    head.appendChild(th);
  }
  const body = table.createTBody();
  for (const v of b.vehicles) {
    const row = body.insertRow();
    row.className = v.stale ? "stale" : (v.bunched ? "bunched" : "");
    row.dataset.vehicle = v.vehicle_id;
    for (const text of [v.vehicle_id, v.bus, v.trip_id ?? "-", v.action, fmt(v.speed_mps, 1), v.next_stop_name,
                        v.expected_arrival_s, fmt(v.late_s, 0), fmt(v.headway_ahead_s, 0),
                        fmt(v.headway_behind_s, 0)]) {
      row.insertCell().textContent = String(text);
    }
    const flag = document.createElement("span");
    flag.className = v.bunched ? "tag bunched" : "";
    flag.textContent = v.bunched ? "bunched" : "";
    row.insertCell().appendChild(flag);
    row.insertCell().textContent = fmt(v.report_age_s, 0);
    const tag = document.createElement("span");
    tag.className = "tag state";
    tag.textContent = v.stale ? "stale" : "live";
    row.insertCell().appendChild(tag);
  }
  return table;
}

function render(b) {
  document.getElementById("t").textContent = b.t_s;
  document.getElementById("count").textContent = b.vehicles.length;
  document.getElementById("accepted").textContent = b.accepted;
  document.getElementById("rejected").textContent = Object.values(b.rejected).reduce((x, y) => x + y, 0);
  document.getElementById("rule").textContent = "scheduled headway " + fmt(b.scheduled_headway_s, 0) +
    " s; a bus is flagged bunched when its headway ahead or behind is under " + Math.round(100 * b.bunching_share) +
    "% of it (" + fmt(b.bunching_share * b.scheduled_headway_s, 0) + " s); headways at the route's scheduled pace";
  document.getElementById("map").replaceChildren(drawMap(b));
  document.getElementById("timespace").replaceChildren(drawTimeSpace(b));
  document.getElementById("buses").replaceChildren(drawTable(b));
  const unknown = document.getElementById("unknown");
  const ids = b.unknown || {vehicles: [], trips: []};
  unknown.textContent = (ids.vehicles.length || ids.trips.length) ?
    "unknown: vehicles " + (ids.vehicles.map(u => u.id + " (" + u.reports + ")").join(", ") || "-") +
    "; trips " + (ids.trips.map(u => u.id + " (" + u.reports + ")").join(", ") || "-") : "";
  const d = document.body.dataset;
  d.updates = String(Number(d.updates) + 1);
  d.lastT = String(b.t_s);
  if (!d.firstT) d.firstT = String(b.t_s);
  d.route = b.route;
  d.stale = String(b.vehicles.filter(v => v.stale).length);
  d.bunched = String(b.vehicles.filter(v => v.bunched).length);
}

async function loadRoutes() {
  const r = await fetch("/v1/routes", {cache: "no-store"});
  const routes = await r.json();
  const select = document.getElementById("route");
  const keep = chosen;
  select.replaceChildren();
  for (const route of routes) {
    const option = document.createElement("option");
    option.value = route.route;
    option.textContent = route.route + " (" + route.tracked + " of " + route.buses + " buses" +
      (route.stale ? ", " + route.stale + " stale" : "") + ")";
    select.appendChild(option);
  }
  if (!routes.some(x => x.route === keep)) chosen = routes.length ? routes[0].route : null;
  select.value = chosen;
  document.body.dataset.routes = String(routes.length);
}

document.getElementById("route").addEventListener("change", e => {
  chosen = e.target.value;
  const url = new URL(location.href);
  url.searchParams.set("route", chosen);
  history.replaceState(null, "", url);
  poll(false);
});

let polls = 0;
async function poll(again = true) {
  try {
    if (polls++ % 10 === 0 || chosen === null) await loadRoutes();
    if (chosen !== null) {
      const r = await fetch("/v1/routes/" + encodeURIComponent(chosen) + "/board", {cache: "no-store"});
      render(await r.json());
    }
    document.getElementById("error").textContent = "";
  } catch (e) {
    document.getElementById("error").textContent = "service unreachable: showing the last advice";
  }
  if (again) setTimeout(poll, interval);
}
poll();
