"""A ground layer of more robots than a Zenoh channel holds (256), on real sessions.

The bridge's token query used to fill the default reply channel inside get() and stall the
session (no pose, no close) from ~260 robots on; an event put from inside a token callback
stalled it too. Both are covered here with 300 robots and events emitted from the callback.
"""

from __future__ import annotations

import json
import threading

from gcs.zenoh.ground_bridge import GroundBridge
from planner.scenario import from_dict, read_mapping
from protocol import ground as proto
from protocol.zenoh_session import loopback_config, open_session
from tests.support.zenoh_helpers import SARASOTA, endpoint, free_port, wait_until
from vehicles_sim.clock import SimClock
from vehicles_sim.ground_fleet import GroundFleet

N_ROBOTS = 300


def many_robots(tmp_path, n: int):
    data = read_mapping(SARASOTA)
    r = data["region"]
    data["incident"] = f"test-many-{tmp_path.name[-12:]}".replace("_", "-")
    data["agents"] = [{"id": f"ugv-{i + 1}", "type": "ground_robot", "speed_mps": 1.25,
                       "start": [r["xmin"] + (r["xmax"] - r["xmin"]) * (i + 0.5) / n,
                                 r["ymin"] + (r["ymax"] - r["ymin"]) * ((7 * i) % n + 0.5) / n]}
                      for i in range(n)]
    return from_dict(data)


def test_three_hundred_robots_found_posed_and_announced(tmp_path):
    scenario = many_robots(tmp_path, N_ROBOTS)
    port = free_port()
    robots = {a.id for a in scenario.ground_agents}
    heard: list[str] = []
    lock = threading.Lock()

    def on_event(sample) -> None:
        event = json.loads(sample.payload.to_bytes())
        with lock:
            heard.append(event["vehicle"])

    with GroundFleet(scenario, clock=SimClock(1.0),
                     zenoh_config=loopback_config(listen=[endpoint(port)])):
        watcher = open_session(loopback_config(connect=[endpoint(port)], mode="client"))
        holder: dict[str, GroundBridge] = {}

        def on_change(robot: str, alive: bool) -> None:  # as the run does: an event, at once
            if alive and "bridge" in holder:
                holder["bridge"].publish_event({"t": 0.0, "type": "robot_found",
                                                "vehicle": robot})

        try:
            watcher.declare_subscriber(proto.events_key(scenario.incident), on_event)
            bridge = GroundBridge(scenario.incident, scenario.origin,
                                  loopback_config(connect=[endpoint(port)]),
                                  on_change=on_change, known_robots=robots)
            holder["bridge"] = bridge
            try:
                assert wait_until(lambda: set(bridge.poses()) == robots, 60.0), (
                    f"{len(bridge.poses())} of {N_ROBOTS} poses")
                for robot in sorted(robots)[:5]:  # the callback's events do go out
                    bridge.publish_event({"t": 1.0, "type": "robot_found", "vehicle": robot})
                assert wait_until(lambda: len(heard) >= 5, 30.0)
            finally:
                closer = threading.Thread(target=bridge.close, daemon=True)
                closer.start()
                closer.join(timeout=30.0)
                assert not closer.is_alive(), "the bridge did not close"
        finally:
            watcher.close()
