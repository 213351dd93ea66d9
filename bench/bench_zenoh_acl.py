"""What the secured Zenoh fleet costs: a pose round trip through the router, secured vs plain.

One round trip: the robot puts its pose -> the GCS's pose subscriber gets it and puts a goal
-> the robot's goal subscriber gets it. Three routers, each a Python session in router mode
on a free loopback port, measured in the same run with the same payloads:

- plain:    tcp, no authentication, no ACL (the loopback default's shape);
- tls:      mTLS with the certificates `gcs keys zenoh` writes, ACL off;
- tls+acl:  what `gcs router --config DIR/router.json5` runs (mTLS and the default-deny ACL).

The router and both clients run in this process (one GIL), so absolute times include Python
callbacks; the ratios against `plain` are the figures to read.

    python bench/bench_zenoh_acl.py [--trips 2000]
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from protocol import ground as proto  # noqa: E402
from protocol.zenoh_security import write_fleet  # noqa: E402
from protocol.zenoh_session import (  # noqa: E402
    ZenohSettings,
    config_from_args,
    loopback_config,
    open_session,
)

INCIDENT = f"bench-acl-{os.getpid()}"
ROBOT = "ugv-1"
POSE = proto.encode_pose((-210.0, -140.0), 27.3367, -82.5301, 1.25, 12.4)
GOAL = proto.encode_goal((-200.0, -130.0), 27.3368, -82.5300, 1.25, 1, 12.4)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _without_acl(path: Path) -> ZenohSettings:
    body = json.loads(path.read_text().split("\n", 1)[1])
    body["access_control"]["enabled"] = False
    return ZenohSettings(json.dumps(body), f"{path.name} without ACL")


def setups(tmp: Path) -> dict[str, tuple[ZenohSettings, ZenohSettings, ZenohSettings]]:
    """name -> (router, gcs client, robot client) settings."""
    port = free_port()
    plain = (
        loopback_config(listen=[f"tcp/127.0.0.1:{port}"], mode="router"),
        loopback_config(connect=[f"tcp/127.0.0.1:{port}"], mode="client"),
        loopback_config(connect=[f"tcp/127.0.0.1:{port}"], mode="client"),
    )
    out: dict[str, tuple[ZenohSettings, ZenohSettings, ZenohSettings]] = {"plain": plain}
    for name, acl in (("tls", False), ("tls+acl", True)):
        files = write_fleet(tmp / name, INCIDENT, [ROBOT], listen=f"tls/127.0.0.1:{free_port()}")
        router = (config_from_args(None, str(files.router_config)) if acl
                  else _without_acl(files.router_config))
        out[name] = (router, config_from_args(None, str(files.clients["gcs"])),
                     config_from_args(None, str(files.clients[ROBOT])))
    return out


def round_trips(settings: tuple[ZenohSettings, ZenohSettings, ZenohSettings], trips: int,
                warmup: int = 100) -> np.ndarray:
    router_s, gcs_s, robot_s = settings
    router = open_session(router_s)
    gcs, robot = open_session(gcs_s), open_session(robot_s)
    try:
        goal_pub = gcs.declare_publisher(proto.goal_key(INCIDENT, ROBOT))
        gcs.declare_subscriber(proto.all_poses_key(INCIDENT), lambda _s: goal_pub.put(GOAL))
        arrived = threading.Event()
        robot.declare_subscriber(proto.goal_key(INCIDENT, ROBOT), lambda _s: arrived.set())
        pose_pub = robot.declare_publisher(proto.pose_key(INCIDENT, ROBOT))
        _wait(lambda: pose_pub.matching_status.matching and goal_pub.matching_status.matching)
        times = np.empty(trips + warmup)
        for i in range(trips + warmup):
            arrived.clear()
            t0 = time.perf_counter()
            pose_pub.put(POSE)
            if not arrived.wait(5.0):
                raise RuntimeError(f"round trip {i} lost")
            times[i] = time.perf_counter() - t0
        return times[warmup:]
    finally:
        gcs.close()
        robot.close()
        router.close()


def _wait(predicate: Callable[[], bool], timeout: float = 10.0) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        if time.monotonic() > deadline:
            raise RuntimeError("publishers never matched their subscribers")
        time.sleep(0.01)


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--trips", type=int, default=2000)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        configs = setups(Path(tmp))
        results = {name: round_trips(cfg, args.trips) for name, cfg in configs.items()}
    base = float(np.median(results["plain"]))
    print(f"pose -> GCS -> goal -> robot round trip, {args.trips} trips each, microseconds")
    print(f"{'router':<9} {'median':>8} {'p95':>8} {'ratio':>6}")
    for name, t in results.items():
        med, p95 = float(np.median(t)), float(np.percentile(t, 95))
        print(f"{name:<9} {med * 1e6:8.0f} {p95 * 1e6:8.0f} {med / base:6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
