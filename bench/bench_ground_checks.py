"""The cost of the Zenoh input checks per message: decode + checks vs decode alone.

Poses: protocol.ground.robot_of_key + decode_pose (decode alone) vs GroundBridge._on_pose
(the same decode, then the t window, the store and the refusal counts) on a bridge with no
peers. Goals: decode_goal vs SimGroundRobot.on_goal_payload (decode, seq window, store).
In one process, no network: the checks' own cost. Median of repeats, ns per message.

    python bench/bench_ground_checks.py [--messages 20000] [--repeats 7]
"""

from __future__ import annotations

import argparse
import socket
import statistics
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from gcs.zenoh.ground_bridge import GroundBridge  # noqa: E402
from planner.scenario import load  # noqa: E402
from protocol import ground as proto  # noqa: E402
from protocol.zenoh_session import loopback_config  # noqa: E402
from vehicles_sim.ground_robot import RobotSpec, SimGroundRobot  # noqa: E402


class _Payload:
    def __init__(self, data: bytes) -> None:
        self._data = data

    def to_bytes(self) -> bytes:
        return self._data


class _Sample:
    """What GroundBridge._on_pose reads of a zenoh.Sample."""

    def __init__(self, key: str, data: bytes) -> None:
        self.key_expr = key
        self.payload = _Payload(data)


def _per_message_ns(fn, items: list, repeats: int) -> float:  # type: ignore[no-untyped-def]
    runs = []
    for _ in range(repeats):
        start = time.perf_counter_ns()
        for item in items:
            fn(item)
        runs.append((time.perf_counter_ns() - start) / len(items))
    return statistics.median(runs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=7)
    args = ap.parse_args()
    scenario = load(REPO / "configs" / "sarasota.yaml")
    origin, incident = scenario.origin, scenario.incident
    n = args.messages

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    bridge = GroundBridge(incident, origin, loopback_config(listen=[f"tcp/127.0.0.1:{port}"]))
    key = proto.pose_key(incident, "ugv-1")
    # t advancing 0.2 s per pose, as a 5 Hz robot at 1x: every one passes the window.
    bridge._t_window_rate = 1e9  # the window itself is computed, only never exceeded
    poses = [_Sample(key, proto.encode_pose((1.0, 2.0), 27.3, -82.5, 1.0, 0.2 * i))
             for i in range(n)]

    def decode_pose(sample: _Sample) -> None:
        proto.robot_of_key(sample.key_expr, incident, "/pose")
        proto.decode_pose(sample.payload.to_bytes(), origin)

    rows = {}
    try:
        checked = []
        for _ in range(args.repeats):  # t must grow across repeats: start each afresh
            bridge._poses.clear()
            checked.append(_per_message_ns(bridge._on_pose, poses, 1))
        rows["pose"] = (_per_message_ns(decode_pose, poses, args.repeats),
                        statistics.median(checked))
        assert not bridge.rejected(), bridge.rejected()
    finally:
        bridge.close()

    robot = SimGroundRobot(RobotSpec("ugv-1", "ground_robot", (0.0, 0.0), 1.0, 1.0),
                           incident, origin, 0.02)
    goals = [proto.encode_goal((1.0, 2.0), 27.3, -82.5, 1.0, 1_000 + i, 0.0) for i in range(n)]

    def goal_checked(payload: bytes) -> None:
        robot.on_goal_payload(payload, 0.0)

    def goal_decode(payload: bytes) -> None:
        proto.decode_goal(payload, origin)

    checked = []
    for _ in range(args.repeats):  # the seq must grow across repeats: reset between them
        robot.reset_seq()
        checked.append(_per_message_ns(goal_checked, goals, 1))
    rows["goal"] = (_per_message_ns(goal_decode, goals, args.repeats), statistics.median(checked))
    assert not robot.rejected, robot.rejected

    print(f"{'message':8} {'decode ns':>10} {'decode+checks ns':>17} "
          f"{'checks ns':>10} {'ratio':>6}")
    for kind, (alone, full) in rows.items():
        print(f"{kind:8} {alone:10.0f} {full:17.0f} {full - alone:10.0f} {full / alone:6.2f}")


if __name__ == "__main__":
    main()
