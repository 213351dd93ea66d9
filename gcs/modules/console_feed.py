"""The live console's vehicle table, refreshed every tick from the latest states."""

from __future__ import annotations

import time
from typing import Any

from gcs.core.module import RunModule
from gcs.modules.operator import is_held
from gcs.ui.console import VehicleStatus


class ConsoleFeed(RunModule):
    def __init__(self, ctx: Any) -> None:
        super().__init__(ctx)
        self._types = {a.id: a.type for a in ctx.scenario.ground_agents}
        self._types.update({d.sensor_id: "dropped_sensor" for d in ctx.plan.drops})
        self._shown: dict[str, tuple[Any, ...]] = {}  # robot -> what its row was made of

    def on_tick(self, t: float) -> None:
        console = self.ctx.console
        now_wall = time.monotonic()
        for track in self.ctx.drones:
            v = track.vehicle.state()
            if v is None:
                continue
            p = v.position
            with track.lock:
                landed = track.machine.landed
            console.update_vehicle(VehicleStatus(
                id=track.name, type="drone", sysid=v.sysid, mode=v.mode, armed=v.armed,
                lat=p.lat if p else None, lon=p.lon if p else None,
                alt=p.relative_alt_m if p else None, speed=v.ground_speed_mps,
                battery_pct=v.battery_pct, last_seen=now_wall - v.heartbeat_age_s,
                lost=v.lost, held=is_held(track, v.mode), landed=landed,
            ))
        bridge, ground = self.ctx.bridge, self.ctx.ground
        if bridge is None or ground is None:
            return
        poses, alive, layer = bridge.poses(), bridge.alive(), ground.layer_ids()
        wall = time.time()
        readings = self.ctx.last_readings()
        rows = []
        for rid, pose in poses.items():
            ppm = readings[rid][0] if rid in readings else None
            basis = (rid in alive, rid in layer, ppm)
            shown = self._shown.get(rid)
            if shown is not None and shown[0] is pose and shown[1] == basis:
                continue  # only the rows that changed: 500 robots, most between two poses
            self._shown[rid] = (pose, basis)
            rows.append(VehicleStatus(
                id=rid, type=self._types.get(rid, "ground_robot"), lat=pose.lat, lon=pose.lon,
                enu=pose.enu, speed=pose.speed_mps,
                last_seen=now_wall - max(0.0, wall - pose.received_wall),
                lost=rid not in alive, mode="layer" if rid in layer else None, ppm=ppm,
            ))
        console.update_vehicles(rows)
