"""Goals out to the ground robots: one put per robot on its `.../goal` key, fleet-sized.

A replan sends hundreds of goals, so what can be done once is: the key and publisher of a
robot are made the first time (or ahead, `prepare`), the batch is validated and converted
to latitude/longitude in one numpy pass, and each payload is formatted directly
(protocol.ground.encode_goal_fields). Goal `seq` follows the wall clock in milliseconds and
grows by at least one per goal (see gcs.zenoh.ground_bridge).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np
import zenoh

from planner.geo import enu_to_geodetic
from planner.scenario import Origin
from protocol import ground as proto


class GoalSender:
    def __init__(self, session: zenoh.Session, incident: str, origin: Origin,
                 send_ros2: dict[str, Callable[[tuple[float, float], float], None]]) -> None:
        """`send_ros2`: the robots reached over ROS 2, by id: how to send each its goal."""
        self._session = session
        self._incident = incident
        self._origin = origin
        self._ros2 = send_ros2
        self.lock = threading.Lock()  # its own: pose callbacks must not wait for a batch
        self.seq_base = time.time_ns() // 1_000_000
        self.seq: dict[str, int] = {}
        self._publishers: dict[str, zenoh.Publisher] = {}

    def prepare(self, robots: set[str] | list[str]) -> None:
        """Declare the publishers of `robots` now, not in the first replan."""
        for robot in robots:
            if robot not in self._ros2:
                with self.lock:
                    self._publisher(robot)

    def _publisher(self, robot: str) -> zenoh.Publisher:
        publisher = self._publishers.get(robot)
        if publisher is None:
            key = proto.goal_key(self._incident, robot)  # validates the id
            publisher = self._session.declare_publisher(key, encoding="application/json")
            self._publishers[robot] = publisher
        return publisher

    def send(self, goals: dict[str, tuple[float, float]], speeds: dict[str, float] | None,
             t: float) -> dict[str, int]:
        """Send each robot its goal ([east, north] m); the seq used per robot. Everything is
        validated before anything is sent: a bad entry sends no goal at all."""
        for robot in goals:
            if robot not in self._publishers and robot not in self._ros2:
                proto.validate_id(robot)
        points = np.array([[float(e), float(n)] for e, n in goals.values()], dtype=float)
        if points.size and not np.all(np.abs(points) <= proto.MAX_ENU_M):
            raise ValueError(f"goals must be finite and within {proto.MAX_ENU_M:g} m of the origin")
        speeds = speeds or {}
        for robot, speed in speeds.items():
            if not 0.0 <= float(speed) <= proto.MAX_SPEED_MPS:
                raise ValueError(f"speed of {robot} = {speed}: expected 0-{proto.MAX_SPEED_MPS}")
        if not np.isfinite(t):
            raise ValueError(f"goal t = {t}: not a finite number")
        if not goals:
            return {}
        sent: dict[str, int] = {}
        robots = list(goals)
        if self._ros2:
            with self.lock:
                for robot in [r for r in robots if r in self._ros2]:  # in their own frames
                    self._ros2[robot](goals[robot], t)
                    sent[robot] = self.seq[robot] = self.seq.get(robot, self.seq_base) + 1
            robots = [r for r in robots if r not in self._ros2]
            if not robots:
                return sent
            points = np.array([goals[r] for r in robots], dtype=float).reshape(-1, 2)
        # One vectorised conversion for the whole batch (a replan sends every robot a goal).
        lats, lons, _ = enu_to_geodetic(points[:, 0], points[:, 1], np.zeros(len(points)),
                                        self._origin)
        now_ms = time.time_ns() // 1_000_000
        encode = proto.encode_goal_fields
        t_text = repr(float(t))
        with self.lock:
            for robot, (east, north), lat, lon in zip(
                robots, points.tolist(), np.atleast_1d(lats).tolist(),
                np.atleast_1d(lons).tolist(), strict=True,
            ):
                seq = max(self.seq.get(robot, self.seq_base) + 1, now_ms)
                self.seq[robot] = seq
                speed = speeds.get(robot)
                # Put as soon as encoded: the first robots need not wait for the last.
                self._publisher(robot).put(encode(east, north, lat, lon,
                                                  None if speed is None else float(speed),
                                                  seq, t_text))
                sent[robot] = seq
        return sent
