// The live incident map. Everything it loads comes from the GCS that served it: no tiles,
// fonts or scripts from anywhere else. State arrives over the WebSocket (api/ws); the page
// draws the region, fence, importance field, Voronoi cells, vehicles, trails, drops and the
// live estimate of the plume's source.
"use strict";

const TOKEN = new URLSearchParams(location.search).get("token");
const withToken = (path) => (TOKEN ? `${path}${path.includes("?") ? "&" : "?"}token=${encodeURIComponent(TOKEN)}` : path);
const COLORS = {
  estimate: "#6a1b9a",
  idle: "#7b8794", armed: "#e08e00", air: "#1f6feb", dropped: "#8e24aa", landed: "#2e7d32",
  lost: "#d62828", robot: "#00838f", sensor: "#c2185b",
};
const NO_FLY = "#b10026";
const COMMAND_LABELS = { hold: "Hold", resume: "Resume", rtl: "Return", land: "Land", abort: "Abort" };
const ALARM_EVENTS = new Set(["lost", "link_lost", "robot_lost", "rejected_release", "error", "aborted", "level_exceeded"]);
const STALE_LINK_S = 3;
const STOPPED_DRONE_SHAPE = (color) =>
  `<circle r="9" fill="${color}" stroke="#fff" stroke-width="2"/><circle r="3" fill="#fff"/>`;

const map = L.map("map", { zoomControl: false, attributionControl: false });
L.control.zoom({ position: "bottomleft" }).addTo(map);
L.control.scale({ imperial: false, maxWidth: 160 }).addTo(map);
const legend = L.control({ position: "bottomright" });
legend.onAdd = () => {
  const div = L.DomUtil.create("div", "map-legend");
  L.DomEvent.disableClickPropagation(div);
  // Folds away (it is long): every symbol the map draws is in it.
  div.innerHTML = "<details open><summary>legend</summary>" + [
    `<svg width="16" height="16" viewBox="-15 -15 30 30"><path d="M0,-13 L9,10 L0,5 L-9,10 Z" fill="${COLORS.air}"/></svg> drone (pointing where it flies)`,
    `<svg width="16" height="16" viewBox="-15 -15 30 30">${STOPPED_DRONE_SHAPE(COLORS.air)}</svg> drone, stopped (no heading)`,
    `<svg width="16" height="16" viewBox="-9 -9 18 18"><circle r="6" fill="#fff" stroke="#1d2733" stroke-width="2"/></svg> staging point`,
    `<svg width="16" height="16" viewBox="-9 -9 18 18"><circle r="2.5" fill="none" stroke="#444" stroke-width="1.5"/></svg> ground robot's goal (its cell's centre)`,
    `<svg width="16" height="16" viewBox="-9 -9 18 18"><circle r="7" fill="${COLORS.robot}"/></svg> ground robot`,
    `<svg width="16" height="16" viewBox="-9 -9 18 18"><rect x="-6" y="-6" width="12" height="12" fill="${COLORS.sensor}"/></svg> dropped sensor`,
    `<svg width="16" height="16" viewBox="-9 -9 18 18"><circle r="7" fill="none" stroke="${COLORS.dropped}" stroke-width="2" stroke-dasharray="4 3"/></svg> planned drop`,
    `<svg width="16" height="16" viewBox="-9 -9 18 18"><circle r="7" fill="rgba(142,36,170,0.12)" stroke="${COLORS.dropped}" stroke-width="2" stroke-dasharray="3 2"/></svg> re-targeted drop`,
    `<svg width="16" height="16" viewBox="-9 -9 18 18"><rect x="-5" y="-5" width="10" height="10" transform="rotate(45)" fill="${COLORS.dropped}"/></svg> actual drop`,
    `<svg width="16" height="16" viewBox="-9 -9 18 18"><circle r="7" fill="${COLORS.lost}"/></svg> lost (drone or robot)`,
    `<svg width="16" height="16" viewBox="-8 -8 16 16"><circle r="7" fill="#d62728" stroke="#fff" stroke-width="1.5"/><text y="4" text-anchor="middle" font-size="11" font-weight="bold" fill="#fff">!</text></svg> reading above a level of concern`,
    `<svg width="16" height="16"><path d="M1,13 C5,3 10,13 15,3" stroke="${COLORS.air}" stroke-width="2" fill="none"/></svg> trail`,
    `<svg width="16" height="16"><rect x="1" y="3" width="14" height="10" fill="rgba(0,131,143,0.08)" stroke="${COLORS.robot}" stroke-width="1.5"/></svg> ground robot's cell (Voronoi)`,
    `<svg width="16" height="16"><rect x="1" y="3" width="14" height="10" fill="none" stroke="#1d2733" stroke-width="2"/></svg> region`,
    `<svg width="16" height="16"><line x1="0" y1="8" x2="16" y2="8" stroke="${COLORS.lost}" stroke-width="2" stroke-dasharray="5 3"/></svg> fence`,
    `<svg width="16" height="16"><rect x="1" y="3" width="14" height="10" fill="rgba(177,0,38,0.3)" stroke="${NO_FLY}" stroke-width="2"/></svg> no-fly zone (with the route round it)`,
    `<svg width="16" height="16" viewBox="-9 -9 18 18"><ellipse rx="8" ry="4" fill="none" stroke="${COLORS.estimate}" stroke-width="2"/><path d="M-3,0 L3,0 M0,-3 L0,3" stroke="${COLORS.estimate}" stroke-width="2"/></svg> estimated source (2σ)`,
    `<svg width="16" height="16"><rect x="1" y="3" width="14" height="10" fill="rgba(214,39,40,0.35)" stroke="#d62728" stroke-width="2"/></svg> threat zone, p ≥ 0.5 (red / orange / yellow: highest level down)`,
    `<svg width="16" height="16"><rect x="1" y="3" width="14" height="10" fill="none" stroke="#ff7f0e" stroke-width="2" stroke-dasharray="4 3"/></svg> threat zone, p ≥ 0.05`,
    `<svg width="16" height="16"><path d="M1,8 L12,8 M8,4 L13,8 L8,12" stroke="#1d2733" stroke-width="2" fill="none"/></svg> wind`,
    `<span class="swatch"></span> importance (hazard; the estimate's once there is one)`,
  ].map((x) => `<div>${x}</div>`).join("") + "</details>";
  return div;
};
legend.addTo(map);
const layers = {
  grid: L.layerGroup().addTo(map),
  zones: L.layerGroup().addTo(map),
  estimate: L.layerGroup().addTo(map),
  cells: L.layerGroup().addTo(map),
  trails: L.layerGroup().addTo(map),
  drops: L.layerGroup().addTo(map),
  vehicles: L.layerGroup().addTo(map),
};
let staticLayer = null;
let importanceOverlay = null;
let importanceShown = 0;
let lastState = null;
const markers = {};   // vehicle id -> marker
const trails = {};    // vehicle id -> polyline
const dropMarkers = {}; // vehicle id -> actual drop marker
const seenEvents = new Set();

// Graticule: lat/lon lines at a round step for the zoom, redrawn on every move.
const GRID_STEPS = [1e-5, 2e-5, 5e-5, 1e-4, 2e-4, 5e-4, 1e-3, 2e-3, 5e-3, 0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1, 2, 5];
function drawGrid() {
  layers.grid.clearLayers();
  const b = map.getBounds();
  const span = Math.max(b.getEast() - b.getWest(), b.getNorth() - b.getSouth());
  const step = GRID_STEPS.find((s) => span / s <= 8) || 10;
  const digits = Math.max(0, -Math.floor(Math.log10(step)));
  const style = { color: "#9aa5b1", weight: 1, opacity: 0.6, interactive: false };
  for (let lat = Math.ceil(b.getSouth() / step) * step; lat < b.getNorth(); lat += step) {
    L.polyline([[lat, b.getWest()], [lat, b.getEast()]], style).addTo(layers.grid);
    label([lat, b.getWest()], `${Math.abs(lat).toFixed(digits)}°${lat >= 0 ? "N" : "S"}`, [-4, 14]);
  }
  for (let lon = Math.ceil(b.getWest() / step) * step; lon < b.getEast(); lon += step) {
    L.polyline([[b.getSouth(), lon], [b.getNorth(), lon]], style).addTo(layers.grid);
    label([b.getNorth(), lon], `${Math.abs(lon).toFixed(digits)}°${lon >= 0 ? "E" : "W"}`, [-3, -4]);
  }
  function label(at, text, anchor) {
    L.marker(at, { interactive: false, keyboard: false,
      icon: L.divIcon({ className: "grid-label", html: text, iconSize: null, iconAnchor: anchor }) })
      .addTo(layers.grid);
  }
}
map.on("moveend zoomend resize", drawGrid);

function lonlatToLatLng(c) { return [c[1], c[0]]; }

function drawStatic(s) {
  staticLayer = s;
  document.getElementById("incident").textContent = `${s.name} · incident ${s.incident}`;
  if (s.tiles) L.tileLayer(withToken(s.tiles), { maxZoom: 22 }).addTo(map).bringToBack();
  importanceOverlay = L.imageOverlay(withToken(s.importance.url), s.importance.bounds, { opacity: 1, interactive: false }).addTo(map);
  L.geoJSON(s.fence, { style: { color: COLORS.lost, weight: 2, dashArray: "8 6", fill: false } }).addTo(map);
  const region = L.geoJSON(s.region, { style: { color: "#1d2733", weight: 2, fill: false } }).addTo(map);
  map.fitBounds(region.getBounds(), { padding: [30, 30] });
  // No-fly zones and the planned routes round them (once the map has a view: Leaflet clips to it).
  if (s.no_fly) {
    L.geoJSON(s.no_fly, { style: { className: "no-fly", color: NO_FLY, weight: 2, fillColor: NO_FLY, fillOpacity: 0.3 },
      onEachFeature: (f, layer) => layer.bindTooltip(`no-fly zone: ${esc(f.properties.name)}`) }).addTo(map);
  }
  for (const r of s.routes || []) {
    L.polyline(r.path, { className: "route", color: COLORS.dropped, weight: 2, dashArray: "6 4", interactive: true })
      .bindTooltip(`route of ${esc(r.vehicle)} round the no-fly zones`).addTo(map);
  }
  if (s.staging) {
    L.circleMarker([s.staging.lat, s.staging.lon], { radius: 6, color: "#1d2733", weight: 2, fillColor: "#fff", fillOpacity: 1,
      className: "staging" }).bindTooltip("staging point").addTo(map);
  }
  for (const d of s.planned_drops) {
    const how = d.method === "place" ? "placed" : "released";
    L.circleMarker([d.lat, d.lon], { radius: 11, color: COLORS.dropped, weight: 2, dashArray: "4 3", fill: false })
      .bindTooltip(`planned drop of ${esc(d.vehicle)} (${esc(d.sensor)}, ${how})`).addTo(layers.drops);
    if (d.release) {  // released upwind of the point by the payload's predicted drift
      L.polyline([[d.release.lat, d.release.lon], [d.lat, d.lon]], { color: COLORS.dropped, weight: 1.5, dashArray: "2 3" })
        .bindTooltip(`${esc(d.vehicle)} releases here, upwind of the point by the payload's fall drift`).addTo(layers.drops);
      L.circleMarker([d.release.lat, d.release.lon], { radius: 3, color: COLORS.dropped, fill: false }).addTo(layers.drops);
    }
    L.circleMarker([d.lat, d.lon], { radius: 2, color: COLORS.dropped, fillOpacity: 1 }).addTo(layers.drops);
  }
  drawGrid();
}

// Vehicles --------------------------------------------------------------------------------
function droneColor(v) {
  switch (v.status) {
    case "lost": case "aborted": return COLORS.lost;
    case "airborne": return COLORS.air;
    case "dropped": return COLORS.dropped;
    case "landed": return COLORS.landed;
    case "started": case "prepared": return COLORS.armed;
    default: return v.armed ? COLORS.armed : COLORS.idle;
  }
}
function vehicleColor(v) {
  if (v.type === "drone") return droneColor(v);
  if (v.lost) return COLORS.lost;
  return v.type === "dropped_sensor" ? COLORS.sensor : COLORS.robot;
}
function droneSvg(color, heading) {
  if (heading == null) return `<svg width="30" height="30" viewBox="-15 -15 30 30">${STOPPED_DRONE_SHAPE(color)}</svg>`;
  return `<svg width="30" height="30" viewBox="-15 -15 30 30" style="transform: rotate(${heading}deg)">` +
    `<path d="M0,-13 L9,10 L0,5 L-9,10 Z" fill="${color}" stroke="#fff" stroke-width="2"/></svg>`;
}
function robotSvg(color, sensor) {
  const shape = sensor ? `<rect x="-6" y="-6" width="12" height="12" rx="2" fill="${color}" stroke="#fff" stroke-width="2"/>`
    : `<circle r="7" fill="${color}" stroke="#fff" stroke-width="2"/>`;
  return `<svg width="18" height="18" viewBox="-9 -9 18 18">${shape}</svg>`;
}
function vehicleIcon(v) {
  const color = vehicleColor(v);
  const drone = v.type === "drone";
  const heading = drone ? headingShown(v) : null;
  const svg = drone ? droneSvg(color, heading) : robotSvg(color, v.type === "dropped_sensor");
  const size = drone ? 30 : 18;
  const shown = drone ? modeShown(v) : (v.level_alarm ? `${v.level_alarm} exceeded` : "");
  const html = `<div class="veh veh-${esc(v.type)} s-${esc(v.status)}${v.level_alarm || v.alarm ? " alarm" : ""}" ` +
    `data-vehicle="${esc(v.id)}" data-lat="${v.lat}" data-lon="${v.lon}" data-status="${esc(v.status)}" ` +
    `data-mode="${esc(v.mode)}" data-shown="${esc(shown)}" data-heading="${heading == null ? "" : heading}">${svg}` +
    `<span class="veh-label">${esc(v.id)}${shown ? " · " + esc(shown) : ""}</span></div>`;
  return L.divIcon({ className: "veh-icon", html, iconSize: [size, size], iconAnchor: [size / 2, size / 2] });
}
function iconKey(v) {
  const heading = headingShown(v);
  return [v.status, v.mode, v.armed, heading == null ? "-" : Math.round(heading), v.lost, v.held,
    v.level_alarm, v.alarm].join("|");
}

function drawVehicles(state) {
  for (const v of state.vehicles) {
    if (v.lat == null || v.lon == null) continue;
    let m = markers[v.id];
    if (!m) {
      m = markers[v.id] = L.marker([v.lat, v.lon], { icon: vehicleIcon(v), keyboard: false,
        zIndexOffset: v.type === "drone" ? 1000 : 0 }).addTo(layers.vehicles);
      m._key = iconKey(v);
    } else {
      m.setLatLng([v.lat, v.lon]);
      if (m._key !== iconKey(v)) { m.setIcon(vehicleIcon(v)); m._key = iconKey(v); }
      const el = m.getElement() && m.getElement().querySelector(".veh");
      if (el) { el.dataset.lat = v.lat; el.dataset.lon = v.lon; }
    }
    m.bindTooltip(tooltipOf(v));
  }
  for (const [id, pts] of Object.entries(state.trails || {})) {
    const v = state.vehicles.find((x) => x.id === id);
    const latlngs = pts.map(lonlatToLatLng);
    if (!trails[id]) {
      trails[id] = L.polyline(latlngs, { color: v ? vehicleColor(v) : "#555", weight: v && v.type === "drone" ? 3 : 2,
        opacity: 0.75, interactive: false }).addTo(layers.trails);
    } else {
      trails[id].setLatLngs(latlngs);
      if (v) trails[id].setStyle({ color: vehicleColor(v) });
    }
  }
}
function tooltipOf(v) {
  const parts = [`<b>${esc(v.id)}</b> (${esc(v.type.replace("_", " "))})`, esc(v.status)];
  if (v.mode) parts.push(`mode ${esc(v.mode)}${v.held ? " (held by the operator)" : ""}`);
  if (v.alarm) parts.push(`<b>alarm</b>: ${esc(v.alarm)}`);
  if (v.level_alarm) parts.push(`<b>${esc(v.level_alarm)} exceeded</b>`);
  if (v.alt != null) parts.push(`alt ${v.alt.toFixed(1)} m`);
  if (v.battery_pct != null) parts.push(`battery ${v.battery_pct} %`);
  if (v.ppm != null) parts.push(`${v.ppm.toPrecision(3)} ppm (${v.c_mg_m3.toPrecision(3)} mg/m³)`);
  return parts.join("<br>");
}

function drawDrops(state) {
  for (const d of state.drops) {
    if (!d.actual || dropMarkers[d.vehicle]) continue;
    const html = `<div class="drop" data-drop="${esc(d.vehicle)}" data-t="${d.t}"><div class="diamond"></div>` +
      `<span class="veh-label">${esc(d.sensor || "sensor")} ${d.method === "place" ? "placed" : "dropped"}` +
      `${d.landing_error_m != null ? ` · landed ${d.landing_error_m.toFixed(1)} m off` : d.error_m != null ? ` · ${d.error_m.toFixed(1)} m off` : ""}</span></div>`;
    const at = d.landing || d.actual;
    dropMarkers[d.vehicle] = L.marker([at.lat, at.lon], { zIndexOffset: 500,
      icon: L.divIcon({ className: "drop-icon", html, iconSize: [22, 22], iconAnchor: [11, 11] }) })
      .bindTooltip(`drop of ${esc(d.vehicle)} at t = ${d.t} s`).addTo(layers.drops);
  }
}

// The live source-term estimate: the source, its 2-sigma ellipse, and the importance
// image drawn again from the estimate the ground layer now covers.
let estimateShown = null;
function drawEstimate(state) {
  if (importanceOverlay && state.importance_version && state.importance_version !== importanceShown) {
    importanceShown = state.importance_version;
    importanceOverlay.setUrl(withToken(`${staticLayer.importance.url}?v=${importanceShown}`));
  }
  const e = state.estimate;
  if (!e || (estimateShown && estimateShown.t === e.t)) return;
  estimateShown = e;
  layers.estimate.clearLayers();
  const pct = e.share_above_threshold != null ? `${(100 * e.share_above_threshold).toFixed(0)} %` : "?";
  const text = `<b>estimated source</b> at t = ${e.t} s<br>` +
    `2σ ellipse ${e.ellipse_2sigma_m.map((x) => x.toFixed(0)).slice(0, 2).join(" x ")} m<br>` +
    `wind from ${e.wind_from_deg != null ? e.wind_from_deg.toFixed(0) : "?"}°, ${e.rate_gps != null ? e.rate_gps.toPrecision(3) : "?"} g/s<br>` +
    `${pct} of ${e.readings} readings above threshold`;
  L.geoJSON(e.ellipse, { interactive: false, style: { className: "estimate-ellipse", color: COLORS.estimate,
    weight: 2, fillColor: COLORS.estimate, fillOpacity: 0.08 } }).addTo(layers.estimate);
  const html = `<div class="estimate" data-estimate-t="${e.t}" data-lat="${e.source.lat}" data-lon="${e.source.lon}">` +
    `<svg width="20" height="20" viewBox="-10 -10 20 20"><path d="M-8,0 L8,0 M0,-8 L0,8" stroke="${COLORS.estimate}" stroke-width="3"/>` +
    `<circle r="4" fill="none" stroke="${COLORS.estimate}" stroke-width="2"/></svg></div>`;
  L.marker([e.source.lat, e.source.lon], { zIndexOffset: 400,
    icon: L.divIcon({ className: "estimate-icon", html, iconSize: [20, 20], iconAnchor: [10, 10] }) })
    .bindTooltip(text).addTo(layers.estimate);
}

// Threat zones: each level of concern exceeded with p >= 0.5 (filled) and p >= 0.05
// (dashed outline), red / orange / yellow from the highest level down, and the wind as an
// arrow from the estimated source; drawn again when the GCS draws new zones.
let zonesShown = null;
function drawZones(state) {
  const z = state.zones;
  if (!z || (zonesShown !== null && zonesShown === z.version)) return;
  zonesShown = z.version;
  layers.zones.clearLayers();
  const features = [...z.features.features].sort((a, b) => (b.properties.p ?? 1) - (a.properties.p ?? 1) || a.properties.ppm - b.properties.ppm);
  for (const f of features) {
    const p = f.properties;
    const pct = p.p == null ? "footprint" : `p-${Math.round(100 * p.p)}`;
    L.geoJSON(f, { style: { className: `zone zone-${p.level} ${pct}`, color: p.stroke, weight: p.dashed ? 2 : 1.5,
      dashArray: p.dashed ? "6 4" : null, fillColor: p.fill, fillOpacity: p["fill-opacity"] } })
      .bindTooltip(`<b>${esc(p.name)}</b><br>${(p.area_m2 / 1e6).toFixed(3)} km² · ${p.downwind_m.toFixed(0)} m downwind<br>${esc(z.basis)} at t = ${z.t != null ? z.t.toFixed(1) : "0"} s`)
      .addTo(layers.zones);
  }
  const w = z.wind;
  const tail = lonlatToLatLng(w.tail), head = lonlatToLatLng(w.head);
  L.polyline([tail, head], { className: "wind-arrow", color: "#1d2733", weight: 3, interactive: false }).addTo(layers.zones);
  const html = `<div class="wind-head" data-from-deg="${w.from_deg}" style="transform: rotate(${w.toward_deg}deg)">` +
    `<svg width="18" height="18" viewBox="-9 -9 18 18"><path d="M0,-8 L6,6 L0,2 L-6,6 Z" fill="#1d2733"/></svg></div>`;
  L.marker(head, { interactive: true, keyboard: false,
    icon: L.divIcon({ className: "wind-icon", html, iconSize: [18, 18], iconAnchor: [9, 9] }) })
    .bindTooltip(`wind from ${w.from_deg.toFixed(0)}°`).addTo(layers.zones);
}

// A re-targeted drone's planned drop moves with it (the report's drops[].planned).
const plannedMarkers = {};
function drawPlanned(state) {
  for (const d of state.drops) {
    if (!d.planned || !(d.retargets && d.retargets.length)) continue;
    const key = `${d.planned.lat},${d.planned.lon}`;
    if (plannedMarkers[d.vehicle] && plannedMarkers[d.vehicle]._key === key) continue;
    if (plannedMarkers[d.vehicle]) plannedMarkers[d.vehicle].remove();
    const html = `<div class="retargeted" data-retargeted="${esc(d.vehicle)}" data-lat="${d.planned.lat}" data-lon="${d.planned.lon}"></div>`;
    plannedMarkers[d.vehicle] = L.marker([d.planned.lat, d.planned.lon], {
      icon: L.divIcon({ className: "retarget-icon", html, iconSize: [22, 22], iconAnchor: [11, 11] }) })
      .bindTooltip(`drop of ${esc(d.vehicle)} re-targeted by the estimate (${d.retargets.length}x)`).addTo(layers.drops);
    plannedMarkers[d.vehicle]._key = key;
  }
}

let cellsShown = null;
function drawCells(state) {
  if (!state.cells || state.cells === cellsShown) return;
  cellsShown = state.cells;
  layers.cells.clearLayers();
  const types = Object.fromEntries(state.vehicles.map((v) => [v.id, v.type]));
  L.geoJSON(state.cells, { interactive: false, style: (f) => {
    const color = types[f.properties.robot] === "dropped_sensor" ? COLORS.sensor : COLORS.robot;
    return { color, weight: 1.5, opacity: 0.8, fillColor: color, fillOpacity: 0.05 };
  } }).addTo(layers.cells);
  for (const f of state.cells.features) {
    if (!f.properties.goal_enu) continue;
    const ring = f.geometry.coordinates[0];
    // the goal is the cell's centroid; marked as a small cross at the ring's mean (close enough)
    const lat = ring.reduce((a, c) => a + c[1], 0) / ring.length;
    const lon = ring.reduce((a, c) => a + c[0], 0) / ring.length;
    L.circleMarker([lat, lon], { radius: 2, color: "#444", weight: 1, interactive: false }).addTo(layers.cells);
  }
}

// Panel -----------------------------------------------------------------------------------
function fmtClock(t) {
  if (t == null) return "—";
  const s = Math.max(0, Math.floor(t));
  return `${Math.floor(s / 60)}:${String(s % 60).padStart(2, "0")}`;
}
function headline(state) {
  const drones = state.vehicles.filter((v) => v.type === "drone");
  if (state.finished) return ["RUN OVER", state.failures.length ? "alarm" : "done"];
  if (drones.some((d) => d.status === "lost")) return ["DRONE LOST", "alarm"];
  if (drones.some((d) => d.status === "aborted")) return ["ABORTED", "alarm"];
  const done = state.drops.filter((d) => d.actual).length;
  if (drones.some((d) => d.status === "airborne")) return ["DRONE IN FLIGHT", "flying"];
  if (drones.some((d) => ["LOITER", "BRAKE", "HOLD", "AUTO.LOITER"].includes(d.mode) && d.alt > 1))
    return ["DRONE HOLDING (OPERATOR)", "flying"];
  const returning = drones.some((d) => d.status === "dropped" && d.alt != null && d.alt > 1);
  if (done && done === state.drops.length) return [returning ? "DRONE RETURNING" : "SENSORS DROPPED", "dropped"];
  if (!state.launched) return ["PREPARING", "waiting"];
  return ["GROUND LAYER COVERING", "dropped"];
}
function drawFindGcs(find) {
  const el = document.getElementById("find-gcs");
  if (!find || !find.zenoh) { el.hidden = true; return; }
  el.hidden = false;
  el.textContent = `zenoh ${find.zenoh} · ${find.command}`;
}

function drawPanel(state) {
  drawFindGcs(state.find);
  const [text, cls] = headline(state);
  document.getElementById("headline").textContent = text;
  document.getElementById("status").className = `status-${cls}`;
  document.getElementById("clock").textContent = fmtClock(state.t);
  document.getElementById("loss").textContent = state.loss == null ? "—" : state.loss.toFixed(3);
  const planned = state.drops.length, done = state.drops.filter((d) => d.actual).length;
  document.getElementById("drop-count").textContent = `${done} / ${planned}`;
  const available = state.operator && state.operator.available;
  document.getElementById("operator-note").hidden = !!available;

  const drones = state.vehicles.filter((v) => v.type === "drone");
  const box = document.getElementById("drones");
  for (const v of drones) {
    let card = [...box.children].find((c) => c.dataset.card === v.id);
    if (!card) {
      card = document.createElement("div");
      card.dataset.card = v.id;
      card.innerHTML = `<div class="top"><span class="name">${esc(v.id)}</span><span class="badge"></span></div>` +
        `<div class="facts"></div><div class="alarm-line" hidden></div><div class="commands"></div>`;
      box.appendChild(card);
      addCommandButtons(card.querySelector(".commands"), v.id);
    }
    card.className = `card s-${v.status}${v.held ? " held" : ""}`;
    card.querySelector(".badge").textContent = v.held && v.status !== "landed" ? `${v.status} · held` : v.status;
    const alarm = card.querySelector(".alarm-line");
    alarm.hidden = !v.alarm;
    alarm.textContent = v.alarm ? `alarm: ${v.alarm}` : "";
    const heading = headingShown(v), mode = modeShown(v);
    const bat = v.battery_pct == null ? "—" : `${v.battery_pct} %`;
    const age = v.link_age_s == null ? "—" : `${v.link_age_s.toFixed(1)} s`;
    card.querySelector(".facts").innerHTML =
      `<div><span>mode</span><b data-field="mode">${esc(mode || "—")}</b></div>` +
      `<div><span>armed</span><b>${v.armed ? "ARMED" : "no"}</b></div>` +
      `<div><span>battery</span><b class="${v.battery_pct != null && v.battery_pct < 25 ? "battery-low" : ""}">${bat}</b></div>` +
      `<div><span>link</span><b class="${v.link_age_s > STALE_LINK_S ? "stale" : ""}">${age}</b></div>` +
      `<div><span>alt</span><b>${v.alt == null ? "—" : v.alt.toFixed(0) + " m"}</b></div>` +
      `<div><span>speed</span><b>${v.speed == null ? "—" : v.speed.toFixed(1) + " m/s"}</b></div>` +
      `<div><span>heading</span><b data-field="heading">${heading == null ? "—" : heading.toFixed(0) + "°"}</b></div>` +
      `<div><span>drop</span><b>${v.dropped ? "done" : "pending"}</b></div>`;
  }
  const all = document.getElementById("all-commands");
  if (!all.childElementCount && drones.length) {  // abort is here only: it takes no drone
    all.innerHTML = `<span class="who">all drones:</span>`;
    addCommandButtons(all, null);
  }
  for (const b of document.querySelectorAll("button[data-command]")) b.disabled = !available || state.finished;

  const robots = state.vehicles.filter((v) => v.type !== "drone");
  document.getElementById("robots").innerHTML = robots.map((r) =>
    `<div class="robot-row ${r.type === "dropped_sensor" ? "sensor" : ""} ${r.lost ? "lost" : ""} ${r.level_alarm ? "level-alarm" : ""}" data-robot="${esc(r.id)}">` +
    `<span><span class="dot"></span>${esc(r.id)}</span><span>${esc(r.status)}</span>` +
    `<span class="level" data-level="${esc(r.level_alarm)}">${r.level_alarm ? esc(r.level_alarm) + " exceeded" : ""}</span>` +
    `<span>${r.link_age_s == null ? "" : r.link_age_s.toFixed(1) + " s"}</span>` +
    `<span class="ppm" data-ppm="${r.ppm ?? ""}">${r.ppm == null ? "" : r.ppm.toPrecision(3) + " ppm"}</span></div>`).join("");
  drawChart(state);
}

function addCommandButtons(container, vehicle) {
  for (const [cmd, label] of Object.entries(COMMAND_LABELS)) {
    if (cmd === "abort" && vehicle) continue;  // abort sends every drone home (gcs.modules.operator)
    const b = document.createElement("button");
    b.type = "button";
    b.textContent = label;
    b.dataset.command = cmd;
    if (vehicle) b.dataset.vehicle = vehicle;
    if (cmd === "abort") b.className = "danger";
    b.disabled = true;
    b.title = "operator commands are not available in this run";
    b.addEventListener("click", () => (cmd === "abort" ? confirmAbort(vehicle) : sendCommand(cmd, vehicle, false)));
    container.appendChild(b);
  }
}

// What abort does (gcs.modules.operator): every drone returns to its launch point (RTL) and
// no drop is expected of it any more; resume sends a drone on with its mission again.
const ABORT_TEXT = "Abort every drone? Each one stops its mission and flies back to its launch " +
  "point (RTL), where it lands; no drop is expected of it any more. Resume sends a drone on " +
  "with its mission again.";
function confirmAbort(vehicle) {
  const box = document.getElementById("confirm");
  document.getElementById("confirm-text").textContent = ABORT_TEXT;
  box.hidden = false;
  const yes = document.getElementById("confirm-yes"), no = document.getElementById("confirm-cancel");
  const close = () => { box.hidden = true; yes.onclick = no.onclick = null; };
  no.onclick = () => { close(); logLocal(`abort of ${vehicle || "all drones"} cancelled`); };
  yes.onclick = () => { close(); sendCommand("abort", vehicle, true); };
  no.focus();
}

async function sendCommand(command, vehicle, confirm) {
  logLocal(`${COMMAND_LABELS[command]} → ${vehicle || "all drones"}…`);
  try {
    const headers = { "Content-Type": "application/json" };
    if (TOKEN) headers["X-GCS-Token"] = TOKEN;
    const r = await fetch("api/command", { method: "POST", headers, body: JSON.stringify({ command, vehicle, confirm }) });
    const body = await r.json();
    if (!r.ok) { logLocal(`${command}: ${body.error}`, true); return; }
    for (const res of body.results || []) {
      logLocal(`${res.vehicle}: ${res.command} ${res.acked ? "accepted" : "NOT accepted"}${res.detail ? " (" + res.detail + ")" : ""}`, !res.acked);
    }
  } catch (e) { logLocal(`${command}: ${e}`, true); }
}

// Loss chart: live curve over the planned (offline) one, drops as vertical lines.
function drawChart(state) {
  const cv = document.getElementById("loss-chart");
  const dpr = window.devicePixelRatio || 1;
  const w = cv.clientWidth || 360, h = cv.clientHeight || 130;
  if (cv.width !== w * dpr) { cv.width = w * dpr; cv.height = h * dpr; }
  const g = cv.getContext("2d");
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, w, h);
  const pad = { l: 34, r: 8, t: 8, b: 18 };
  const off = staticLayer ? staticLayer.offline_loss : { t: [], loss: [] };
  const live = state.loss_curve || { t: [], loss: [] };
  const tMax = Math.max(10, state.t || 0, live.t.length ? live.t[live.t.length - 1] : 0,
    Math.min(off.t.length ? off.t[off.t.length - 1] : 0, Math.max(60, (state.t || 0) * 1.5)));
  const x = (t) => pad.l + (t / tMax) * (w - pad.l - pad.r);
  const y = (v) => pad.t + (1 - Math.min(1.05, v) / 1.05) * (h - pad.t - pad.b);
  g.strokeStyle = "#d0d7de"; g.fillStyle = "#5f6b7a"; g.font = "10px system-ui, sans-serif"; g.lineWidth = 1;
  for (const v of [0, 0.25, 0.5, 0.75, 1]) {
    g.beginPath(); g.moveTo(pad.l, y(v)); g.lineTo(w - pad.r, y(v)); g.stroke();
    g.fillText(v.toFixed(2), 4, y(v) + 3);
  }
  g.fillText("0 s", pad.l, h - 4);
  g.fillText(`${Math.round(tMax)} s`, w - pad.r - 34, h - 4);
  const line = (ts, vs, color, dash, width) => {
    if (!ts.length) return;
    g.beginPath(); g.setLineDash(dash); g.strokeStyle = color; g.lineWidth = width;
    ts.forEach((t, i) => { if (t <= tMax) (i ? g.lineTo(x(t), y(vs[i])) : g.moveTo(x(t), y(vs[i]))); });
    g.stroke(); g.setLineDash([]);
  };
  line(off.t, off.loss, "#8c959f", [5, 4], 1.5);
  line(live.t, live.loss, "#1f6feb", [], 2.5);
  g.strokeStyle = COLORS.dropped; g.lineWidth = 2;
  for (const d of state.drops) {
    if (d.t == null) continue;
    g.beginPath(); g.moveTo(x(d.t), pad.t); g.lineTo(x(d.t), h - pad.b); g.stroke();
  }
}

// Event log ---------------------------------------------------------------------------------
function eventText(ev) {
  switch (ev.type) {
    case "drop": return `DROP of ${ev.sensor || "sensor"}${ev.error_m != null ? `, ${ev.error_m.toFixed(1)} m from plan` : ""}`;
    case "statustext": return `autopilot: “${ev.text}”`;
    case "level_exceeded": return `LEVEL EXCEEDED ${ev.level}: ${ev.message || ""}`;
    default: return ev.message ? `${ev.type.replace(/_/g, " ")}: ${ev.message}` : ev.type.replace(/_/g, " ");
  }
}
function addEvents(events) {
  const log = document.getElementById("log");
  for (const ev of events) {
    const key = `${ev.t}|${ev.type}|${ev.vehicle}|${ev.text || ev.message || ""}`;
    if (seenEvents.has(key)) continue;
    seenEvents.add(key);
    const li = document.createElement("li");
    li.className = ev.type === "drop" ? "ev-drop" : ev.type === "statustext" ? "ev-statustext"
      : ALARM_EVENTS.has(ev.type) ? "ev-alarm" : ev.type.startsWith("operator") ? "ev-command" : "";
    li.dataset.type = ev.type;
    li.innerHTML = `<span class="t">${ev.t.toFixed(1)} s</span>${ev.vehicle ? `<span class="v">${esc(ev.vehicle)}</span>` : ""}`;
    li.appendChild(document.createTextNode(eventText(ev)));
    log.prepend(li);
    if (ev.type === "level_exceeded" && ev.lat != null && ev.lon != null) {
      const html = `<div class="level-exceeded" data-level="${esc(ev.level)}" data-robot="${esc(ev.vehicle)}">!</div>`;
      L.marker([ev.lat, ev.lon], { zIndexOffset: 600,
        icon: L.divIcon({ className: "level-icon", html, iconSize: [16, 16], iconAnchor: [8, 8] }) })
        .bindTooltip(`${esc(ev.vehicle)}: ${esc(eventText(ev))} at t = ${ev.t.toFixed(1)} s`).addTo(layers.drops);
    }
  }
  while (log.childElementCount > 400) log.lastElementChild.remove();
}
function logLocal(text, alarm) {
  const log = document.getElementById("log");
  const li = document.createElement("li");
  li.className = alarm ? "ev-alarm" : "ev-command";
  li.dataset.type = "page";
  li.innerHTML = `<span class="t">${lastState ? lastState.t.toFixed(1) + " s" : ""}</span>`;
  li.appendChild(document.createTextNode(text));
  log.prepend(li);
}

// Connection --------------------------------------------------------------------------------
window.gcsMap = { messages: 0, states: 0, firstDropSeenAt: null };
function onState(state) {
  lastState = state;
  window.gcsMap.states += 1;
  if (state.events) addEvents(state.events);
  drawZones(state);
  drawEstimate(state);
  drawCells(state);
  drawVehicles(state);
  drawPlanned(state);
  drawDrops(state);
  drawPanel(state);
  declutterLabels();
}

// Labels of markers (drones first, then drops, then the ground layer) placed so that none
// covers another label or a marker; those that find no room are hidden until a zoom or a
// move makes some (map_text.js: placeLabels).
function declutterLabels() {
  const items = [], labels = {};
  const add = (key, marker, rank) => {
    const el = marker.getElement(), label = el && el.querySelector(".veh-label");
    if (!label || !map.hasLayer(marker)) return;
    const p = map.latLngToContainerPoint(marker.getLatLng());
    const size = marker.options.icon.options.iconSize || [18, 18];
    const r = label.getBoundingClientRect();  // offsetWidth/Height round: a pixel apart
    items.push({ id: key, rank, keep: rank === 0, x: p.x, y: p.y, r: size[0] / 2, w: Math.ceil(r.width) + 1,
      h: Math.ceil(r.height) + 1 });
    labels[key] = { label, size };
  };
  for (const [id, m] of Object.entries(markers)) add(`v:${id}`, m, m.options.zIndexOffset >= 1000 ? 0 : 2);
  for (const [id, m] of Object.entries(dropMarkers)) add(`d:${id}`, m, 1);
  items.sort((a, b) => a.rank - b.rank);
  const origin = map.getContainer().getBoundingClientRect();
  const blocked = [...map.getContainer().querySelectorAll(".leaflet-control")].map((c) => {
    const r = c.getBoundingClientRect();
    return box(r.left - origin.left, r.top - origin.top, r.width, r.height);
  });
  const placed = placeLabels(items, blocked);
  for (const [key, { label, size }] of Object.entries(labels)) {  // every read above, writes here
    const at = placed[key];
    label.dataset.placed = at ? "yes" : "hidden";
    label.style.visibility = at ? "visible" : "hidden";
    if (!at) continue;
    label.style.left = `${size[0] / 2 + at[0]}px`;
    label.style.top = `${size[1] / 2 + at[1]}px`;
  }
}
map.on("zoomend moveend", declutterLabels);
// Increments (gcs/modules/web/delta.py) on the last full state: the changed fields, the
// changed fields of each changed vehicle, the new trail points from their index. null when
// the increment is not on this state (one was missed): the page asks for a full state.
const TRAIL_MAX_POINTS = 600;  // as the GCS keeps
function applyDelta(base, delta) {
  if (!base || base.version !== delta.base) return null;
  const next = { ...base, ...delta, kind: "state" };
  delete next.base;
  delete next.events;  // those were drawn with the full state
  delete next.vehicles_gone;
  const byId = new Map(base.vehicles.map((v) => [v.id, v]));
  for (const change of delta.vehicles || []) {
    const v = { ...(byId.get(change.id) || {}), ...change };
    for (const k of change.unset || []) delete v[k];
    delete v.unset;
    byId.set(change.id, v);
  }
  for (const id of delta.vehicles_gone || []) byId.delete(id);
  next.vehicles = [...byId.values()];
  next.trails = { ...base.trails };
  next.trail_counts = { ...(base.trail_counts || {}) };
  for (const [id, [first, pts]] of Object.entries(delta.trails || {})) {
    const have = next.trail_counts[id] || 0;
    if (first > have) return null;  // points in between never arrived
    const trail = (next.trails[id] || []).concat(pts.slice(have - first));
    next.trails[id] = trail.length > TRAIL_MAX_POINTS ? trail.slice(-TRAIL_MAX_POINTS) : trail;
    next.trail_counts[id] = Math.max(have, first + pts.length);
  }
  return next;
}
function connect() {
  const url = new URL(withToken("api/ws"), location.href);
  url.protocol = location.protocol === "https:" ? "wss:" : "ws:";
  const ws = new WebSocket(url);
  const banner = document.getElementById("link-banner");
  ws.onopen = () => { banner.hidden = true; };
  let asked = false;  // a full state is on its way
  ws.onmessage = (msg) => {
    window.gcsMap.messages += 1;
    const data = JSON.parse(msg.data);
    if (data.kind === "events") addEvents(data.events);
    else if (data.kind === "state") { asked = false; onState(data); }
    else if (data.kind === "delta") {
      window.gcsMap.deltas = (window.gcsMap.deltas || 0) + 1;
      const next = applyDelta(lastState, data);
      if (next) onState(next);
      else if (!asked) { asked = true; window.gcsMap.fullAsked = (window.gcsMap.fullAsked || 0) + 1; ws.send("state"); }
    }
  };
  ws.onclose = () => {
    banner.hidden = false;
    banner.textContent = lastState && lastState.finished ? "The run is over: the GCS has stopped serving."
      : "No connection to the GCS: retrying…";
    if (!(lastState && lastState.finished)) setTimeout(connect, 1000);
  };
}

// The fixed layer and the last state are asked for together and drawn at once; the
// WebSocket follows for what changes (the importance image loads on its own meanwhile).
Promise.all([fetch(withToken("api/static")).then((r) => r.json()),
  fetch(withToken("api/state")).then((r) => r.json())])
  .then(([s, state]) => { drawStatic(s); onState(state); window.gcsMap.firstStateAt = performance.now(); connect(); })
  .catch((e) => { document.getElementById("headline").textContent = `cannot load the map: ${e}`; });
