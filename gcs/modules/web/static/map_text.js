// What the live map writes about a vehicle, and where its labels go: pure functions, no DOM
// and no Leaflet, so that they are tested without a browser (node loads this file too).
"use strict";

const HTML_ESCAPES = { "&": "&amp;", "<": "&lt;", ">": "&gt;", '"': "&quot;", "'": "&#39;" };
// Every text that comes from a vehicle or the scenario goes through this before it is put
// into HTML (ids, modes, names, autopilot messages): a vehicle's bytes are not markup.
function esc(value) {
  return value == null ? "" : String(value).replace(/[&<>"']/g, (c) => HTML_ESCAPES[c]);
}

// Below this ground speed a drone's heading is noise (ArduCopter reports 0 when stopped).
const MOVING_MPS = 0.5;
function headingShown(v) {
  if (v.heading_deg == null || v.speed == null || v.speed < MOVING_MPS) return null;
  if (v.status === "landed") return null;
  return v.heading_deg;
}

// The one word for a vehicle's state: lost first, then landed, then an operator's hold,
// then its mode (a landed copter stays in AUTO: its mode says nothing any more).
function modeShown(v) {
  if (v.lost || v.status === "lost") return "LOST";
  if (v.status === "landed") return "LANDED";
  if (v.held) return "HELD";
  return v.mode || "";
}

// Labels beside markers, first come first placed: each takes the first of four places
// (right, left, above, below its marker) that overlaps neither a marker nor a label placed
// before it, or is hidden; one that must be read (`keep`: a drone's) also tries places
// stacked further up and down beside its marker. items: [{id, x, y, w, h, r, keep}] in
// screen pixels (x, y the marker's centre, r its radius, w x h the label), the most
// important first; blocked: boxes ({x0, y0, x1, y1}) no label may cover (the legend, the
// map's controls). Returns {id: [dx, dy]} (the label's top-left corner from the marker's
// centre) or {id: null}.
function placeLabels(items, blocked = []) {
  const taken = [...blocked, ...items.map((it) => box(it.x - it.r, it.y - it.r, 2 * it.r, 2 * it.r))];
  const placed = {};
  for (const it of items) {
    placed[it.id] = null;
    for (const [dx, dy] of labelPlaces(it)) {
      const b = box(it.x + dx, it.y + dy, it.w, it.h);
      if (!taken.some((t) => overlaps(t, b))) {
        taken.push(b);
        placed[it.id] = [dx, dy];
        break;
      }
    }
  }
  return placed;
}
const KEPT_STACK = 8;  // rows above and below a kept label's own place
function labelPlaces(it) {
  const gap = 3;
  const places = [[it.r + gap, -it.h / 2], [-it.r - gap - it.w, -it.h / 2],
    [-it.w / 2, -it.r - gap - it.h], [-it.w / 2, it.r + gap]];
  for (let k = 1; it.keep && k <= KEPT_STACK; k++) {
    for (const sign of [1, -1]) {
      places.push([it.r + gap, -it.h / 2 + sign * k * it.h], [-it.r - gap - it.w, -it.h / 2 + sign * k * it.h]);
    }
  }
  return places;
}
function box(x, y, w, h) { return { x0: x, y0: y, x1: x + w, y1: y + h }; }
function overlaps(a, b) { return a.x0 < b.x1 && b.x0 < a.x1 && a.y0 < b.y1 && b.y0 < a.y1; }

if (typeof module !== "undefined") module.exports = { esc, headingShown, modeShown, placeLabels, overlaps, box };
