// The live page's script, served as a file: the page's Content-Security-Policy allows no inline script,
// and every text from the service goes in as textContent (never markup), so an id a feed carries is shown, not run.
"use strict";
const SVG = "http://www.w3.org/2000/svg";
const R = 110, C = 175;
const interval = Number(new URLSearchParams(location.search).get("interval_ms") || 1000);

function el(name, attrs, text) {
  const e = document.createElementNS(SVG, name);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
}
function at(frac, r) {  // a loop position as a point: the depot at the bottom, anticlockwise as the circle shape
  const a = Math.PI / 2 + 2 * Math.PI * frac;
  return [C + r * Math.cos(a), C + r * Math.sin(a)];
}
function fmt(x, d) { return x === null || x === undefined ? "-" : Number(x).toFixed(d); }

function render(snap) {
  document.getElementById("t").textContent = snap.t_s;
  document.getElementById("count").textContent = snap.vehicles.length;
  document.getElementById("accepted").textContent = snap.accepted;
  document.getElementById("rejected").textContent = Object.values(snap.rejected).reduce((a, b) => a + b, 0);
  const root = document.getElementById("routes");
  root.replaceChildren();
  for (const route of snap.routes) {
    const box = document.createElement("div");
    box.className = "route";
    box.dataset.route = route.route;
    const svg = el("svg", {width: 2 * C, height: 2 * C, "aria-label": "route " + route.route});
    svg.appendChild(el("circle", {cx: C, cy: C, r: R, class: "loop"}));
    svg.appendChild(el("text", {x: C, y: C, "text-anchor": "middle", class: "buslabel"}, String(route.route)));
    for (const s of route.stops) {
      const [x, y] = at(s.position_m / route.loop_length_m, R);
      const [qx, qy] = at(s.position_m / route.loop_length_m, R + 22);
      svg.appendChild(el("rect", {x: x - 5, y: y - 5, width: 10, height: 10, class: "stop"}));
      svg.appendChild(el("text", {x: qx, y: qy, "text-anchor": "middle", class: "queue"}, s.expected_waiting + " waiting"));
      svg.lastChild.appendChild(el("title", {}, String(s.name)));
    }
    const table = document.createElement("table");
    const head = table.createTHead().insertRow();
    for (const h of ["vehicle", "trip", "advice", "m/s", "next stop", "expected arrival (s)", "late (s)",
                     "report age (s)", ""]) {
      const th = document.createElement("th");
      th.textContent = h;
      head.appendChild(th);
    }
    const body = table.createTBody();
    for (const v of snap.vehicles.filter(v => v.route === route.route)) {
      const frac = v.state.loop_position_m / route.loop_length_m;
      const [x, y] = at(frac, R);
      const cls = "bus" + (v.stale ? " stale" : "") + (v.action === "hold" ? " hold" : "");
      const dot = el("circle", {cx: x, cy: y, r: 8, class: cls, "data-vehicle": v.vehicle_id});
      dot.appendChild(el("title", {}, v.vehicle_id + (v.stale ? " (stale)" : "")));
      svg.appendChild(dot);
      const [lx, ly] = at(frac, R - 20);
      svg.appendChild(el("text", {x: lx, y: ly, "text-anchor": "middle", class: "buslabel"}, String(v.bus)));
      const row = body.insertRow();
      row.className = v.stale ? "stale" : "";
      row.dataset.vehicle = v.vehicle_id;
      for (const text of [v.vehicle_id, v.trip_id ?? "-", v.action, fmt(v.speed_mps, 1), v.next_stop_name,
                          v.expected_arrival_s, fmt(v.state.schedule_deviation_s, 0), fmt(v.report_age_s, 0)]) {
        row.insertCell().textContent = String(text);
      }
      const tag = document.createElement("span");
      tag.className = "tag state";
      tag.textContent = v.stale ? "stale" : "live";
      row.insertCell().appendChild(tag);
    }
    box.appendChild(svg);
    box.appendChild(table);
    root.appendChild(box);
  }
  const unknown = document.getElementById("unknown");
  const ids = snap.unknown || {vehicles: [], trips: []};
  unknown.textContent = (ids.vehicles.length || ids.trips.length) ?
    "unknown: vehicles " + (ids.vehicles.map(u => u.id + " (" + u.reports + ")").join(", ") || "-") +
    "; trips " + (ids.trips.map(u => u.id + " (" + u.reports + ")").join(", ") || "-") : "";
  document.body.dataset.updates = String(Number(document.body.dataset.updates) + 1);
  document.body.dataset.lastT = String(snap.t_s);
  if (!document.body.dataset.firstT) document.body.dataset.firstT = String(snap.t_s);
  document.body.dataset.stale = String(snap.vehicles.filter(v => v.stale).length);
}

async function poll() {
  try {
    const r = await fetch("/v1/advice", {cache: "no-store"});
    render(await r.json());
    document.getElementById("error").textContent = "";
  } catch (e) {
    document.getElementById("error").textContent = "service unreachable: showing the last advice";
  }
  setTimeout(poll, interval);
}
poll();
