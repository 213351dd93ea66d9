"""The live map's increments: what changed between two state snapshots.

A page gets one full state (`{"kind": "state", "version": v, ...}`, trails whole) and then
increments (`{"kind": "delta", "version": v + 1, "base": v, ...}`) that hold only
- the top-level fields whose value changed (`t` always),
- `vehicles`: per changed vehicle its id and the fields that changed (`unset`: the fields
  it no longer has); `vehicles_gone`: ids no longer listed,
- `trails`: per vehicle with new points, [index of the first new point, new points]
  (a point's index counts every point the trail ever had, so a page drops the ones it has).
A page whose version is not the increment's base missed one and asks for the full state
again (it sends "state" on the WebSocket).
"""

from __future__ import annotations

from typing import Any

PER_VEHICLE = ("vehicles", "trails", "trail_counts")


def vehicle_changes(base: dict[str, Any] | None, new: dict[str, Any]) -> dict[str, Any] | None:
    """{"id", changed fields..., "unset": [...]} or None when nothing changed."""
    if base is None:
        return dict(new)
    if base == new:
        return None
    out: dict[str, Any] = {"id": new["id"]}
    out.update({k: v for k, v in new.items() if k not in base or base[k] != v})
    unset = [k for k in base if k not in new]
    if unset:
        out["unset"] = unset
    return out


def state_delta(base: dict[str, Any], new: dict[str, Any]) -> dict[str, Any]:
    """The increment from `base` (a full snapshot) to `new` (trails already incremental)."""
    out: dict[str, Any] = {"t": new.get("t")}
    for key, value in new.items():
        if key in PER_VEHICLE or key == "t":
            continue
        if key not in base or base[key] is not value and base[key] != value:
            out[key] = value
    old = {v["id"]: v for v in base.get("vehicles", [])}
    changed = []
    for vehicle in new.get("vehicles", []):
        change = vehicle_changes(old.get(vehicle["id"]), vehicle)
        if change is not None:
            changed.append(change)
    if changed:
        out["vehicles"] = changed
    listed = {v["id"] for v in new.get("vehicles", [])}
    gone = [vid for vid in old if vid not in listed]
    if gone:
        out["vehicles_gone"] = gone
    if new.get("trails"):
        out["trails"] = new["trails"]
    return out
