"""A GCS connected to a drone from power-up: the positions before its fix are none.

ArduPilot sends GLOBAL_POSITION_INT at lat 0, lon 0 until its EKF has an origin (~41 s after
boot at 1x). The simulated drone does the same. Here the drone's clock is held at power-up
(t = 0) until the GCS (its own process, real MAVLink over TCP) has connected: the GCS sees
the whole pre-fix window however busy the machine is. It must keep every real position and
believe the drop.
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import pytest

from planner.scenario import from_dict  # noqa: E402
from protocol.mavlink import mavutil  # noqa: E402
from protocol.zenoh_session import loopback_config  # noqa: E402
from tests.support.events import read_events
from tests.support.gcs_runs import SPEEDUP, finish, start_gcs
from tests.support.incidents import SMALL_INCIDENT
from tests.support.ports import free_port
from vehicles_sim.clock import SimClock  # noqa: E402
from vehicles_sim.drone_fleet import DroneFleet  # noqa: E402
from vehicles_sim.ground_fleet import GroundFleet  # noqa: E402

POWER_UP_EKF_S = 120.0  # vehicle seconds to "EKF3 IMU0 is using GPS": 3 wall s at 40x


def _pre_fix_positions(tlog: Path) -> int:
    log = mavutil.mavlink_connection(str(tlog))
    count = 0
    while (msg := log.recv_match(type="GLOBAL_POSITION_INT")) is not None:
        count += msg.lat == 0 and msg.lon == 0
    return count


class PowerUpClock(SimClock):
    """A SimClock held at 0 (the drone just powered up) until `release()`."""

    def __init__(self, speedup: float) -> None:
        super().__init__(speedup)
        self._released_at: float | None = None

    def release(self) -> None:
        self._released_at = time.monotonic()

    def now(self) -> float:
        if self._released_at is None:
            return 0.0
        return (time.monotonic() - self._released_at) * self.speedup


def _wait_for_a_client(drones: DroneFleet, gcs, timeout: float = 120.0) -> None:  # type: ignore[no-untyped-def]
    deadline = time.monotonic() + timeout
    while not drones.drones[0].out.connected:
        if gcs.poll() is not None or time.monotonic() > deadline:
            out, err = gcs.communicate()
            pytest.fail(f"the GCS did not connect:\n{out[-2000:]}\n{err[-2000:]}")
        time.sleep(0.02)


# slow: 3 s before the fix, then a whole mission at 40x, ~15 s
@pytest.mark.extended
@pytest.mark.timeout(300)
def test_a_gcs_connected_from_power_up_keeps_its_positions_and_believes_the_drop(tmp_path):
    scenario = from_dict(SMALL_INCIDENT)
    zenoh = f"tcp/127.0.0.1:{free_port()}"
    ground = GroundFleet(scenario, clock=SimClock(SPEEDUP),
                         zenoh_config=loopback_config(listen=[zenoh]))
    clock = PowerUpClock(SPEEDUP)
    drones = DroneFleet(scenario, speedup=SPEEDUP, base_port=0, clock=clock,
                        gps_fix_delay_s=POWER_UP_EKF_S,
                        on_drop=lambda d: ground.spawn(d.sensor_id, "dropped_sensor", d.enu,
                                                       5.0))
    with ground, drones:
        gcs = start_gcs(tmp_path, drones.endpoints[0][2], zenoh, "--t-final", "60")
        try:
            _wait_for_a_client(drones, gcs)
            clock.release()  # the drone boots with the GCS listening
            out, err = finish(gcs, timeout=180)
        finally:
            if gcs.poll() is None:
                gcs.kill()
                gcs.wait()
    assert gcs.returncode == 0, err[-3000:]
    (tlog,) = (tmp_path / "run").glob("*.tlog")
    assert _pre_fix_positions(tlog) > 50  # ~4 Hz for most of the 120 s before the fix
    events = read_events(tmp_path / "events.jsonl")
    warnings = [ev["message"] for ev in events if ev["type"] == "warning"]
    assert not [w for w in warnings if "implausible telemetry" in w or "jumped" in w], warnings
    assert not [ev for ev in events if ev["type"] == "rejected_release"]
    (drop,) = [ev for ev in events if ev["type"] == "drop"]
    assert drop["vehicle"] == "drone-1" and drop["error_m"] < 2.0
    report = json.loads((tmp_path / "report.json").read_text())
    drone = next(v for v in report["vehicles"] if v["id"] == "drone-1")
    assert drone["dropped"] and drone["landed"]
    assert not drone.get("rejected_telemetry"), drone.get("rejected_telemetry")
    assert "0.000000,0.000000" not in out
