"""The Sarasota sortie with a mixed ground fleet, end to end: `gcs plan` with its embedded
simulators, ugv-1 and the dropped sensor-1 on the hazmat interface, ugv-2 (PoseStamped goals,
Odometry in a shifted, turned map frame) and ugv-3 (NavigateToPose goals, NavSatFix) as ROS 2
nodes on rmw_zenoh. Its final loss must be that of the same fleet all on the hazmat interface.

Real processes and real Zenoh on loopback; a watcher session on the robots' endpoint sees
the ROS 2 robots' own traffic (their rmw_zenoh node tokens and odometry), so the mixed run
cannot pass with every robot on the hazmat keys.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import threading
from pathlib import Path

import pytest
import yaml

from protocol.zenoh_session import loopback_config, open_session
from tests.support.zenoh_helpers import REPO, endpoint, free_port

MIXED = REPO / "configs" / "sarasota_mixed.yaml"
SPEEDUP = 40
ODOM_UGV2 = ("0/ugv2/odom/nav_msgs::msg::dds_::Odometry_/"
             "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0")


def run_plan(tmp: Path, scenario: Path, port: int) -> dict:
    tmp.mkdir()
    argv = [sys.executable, "-m", "gcs", "plan", "--scenario", str(scenario),
            "--speedup", str(SPEEDUP), "--zenoh-listen", endpoint(port),
            "--run-dir", str(tmp / "run"), "--report", str(tmp / "report.json"),
            "--events", str(tmp / "events.jsonl")]
    env = dict(os.environ, MAVLINK20="1", PYTHONPATH=str(REPO))
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300, env=env,
                          stdin=subprocess.DEVNULL, cwd=REPO)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    report = json.loads((tmp / "report.json").read_text())
    report["events"] = [json.loads(line) for line in
                        (tmp / "events.jsonl").read_text().splitlines() if line.strip()]
    return report


@pytest.mark.extended
def test_mixed_fleet_sortie_ends_at_the_loss_of_the_all_hazmat_fleet(tmp_path):
    data = yaml.safe_load(MIXED.read_text())
    assert [r["id"] for r in data["ground"]["robots"]] == ["ugv-2", "ugv-3"]
    hazmat = dict(data, incident="sarasota-hazmat-twin",
                  ground={k: v for k, v in data["ground"].items() if k != "robots"})
    twin = tmp_path / "hazmat.yaml"
    twin.write_text(yaml.safe_dump(hazmat), encoding="utf-8")

    # Watch the mixed run's robots: connect to their endpoint as soon as it listens.
    port = free_port()
    odometry: list[int] = []
    nodes: set[str] = set()
    stop = threading.Event()

    def watch() -> None:
        while not stop.is_set():
            try:
                session = open_session(loopback_config(listen=[], connect=[endpoint(port)],
                                                       mode="client"))
                break
            except Exception:
                stop.wait(0.2)
        else:
            return
        session.declare_subscriber(ODOM_UGV2, lambda s: odometry.append(len(s.payload)))
        session.liveliness().declare_subscriber(
            "@ros2_lv/0/**", lambda s: nodes.add(str(s.key_expr).split("/")[7])
            if "/NN/" in str(s.key_expr) else None, history=True)
        stop.wait()
        session.close()

    watcher = threading.Thread(target=watch, daemon=True)
    watcher.start()
    try:
        mixed = run_plan(tmp_path / "mixed", MIXED, port)
    finally:
        stop.set()
        watcher.join(10)
    plain = run_plan(tmp_path / "hazmat", twin, free_port())

    for report in (mixed, plain):
        assert report["completed"] is True and report["ground_converged"] is True
        assert report["rejected"]["zenoh"] == {}
        assert {e["vehicle"] for e in report["events"] if e["type"] == "layer_joined"} == {
            "ugv-1", "ugv-2", "ugv-3", "sensor-1"}
    assert {"%ugv2", "%ugv3"} <= nodes  # the ROS 2 robots were rmw_zenoh nodes
    assert len(odometry) > 100
    assert not [e for e in mixed["events"] if e["type"].startswith("ros2_goal_")]
    print(f"final loss: mixed fleet {mixed['final_loss']:.7f}, all hazmat "
          f"{plain['final_loss']:.7f}, offline {plain['offline']['final_loss']:.7f}")
    assert mixed["final_loss"] == pytest.approx(plain["final_loss"], abs=1e-3)
