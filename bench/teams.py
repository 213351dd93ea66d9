"""What several benchmarks share: free loopback ports and a big synthetic team."""

from __future__ import annotations

import socket
from pathlib import Path

import numpy as np

from planner.scenario import Scenario, from_dict, read_mapping

SARASOTA = Path(__file__).resolve().parents[1] / "configs" / "sarasota.yaml"


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def big_team(n_drones: int, n_ground: int, seed: int = 1,
             incident: str = "bench-gcs") -> Scenario:
    """Sarasota with n drones (sysid 1..n) and n ground robots spread over the region."""
    return from_dict(big_team_data(n_drones, n_ground, seed, incident))


def big_team_data(n_drones: int, n_ground: int, seed: int = 1,
                  incident: str = "bench-gcs") -> dict:
    """big_team's scenario as the mapping a scenario file holds."""
    data = read_mapping(SARASOTA)
    rng = np.random.default_rng(seed)
    r = data["region"]
    agents = [{"id": f"drone-{i + 1}", "type": "drone", "speed_mps": 15, "sysid": i + 1,
               "altitude_m": 30, "payload": {"id": f"sensor-{i + 1}", "speed_mps": 1.25}}
              for i in range(n_drones)]
    for i in range(n_ground):
        start = [float(rng.uniform(r["xmin"], r["xmax"])),
                 float(rng.uniform(r["ymin"], r["ymax"]))]
        agents.append({"id": f"ugv-{i + 1}", "type": "ground_robot", "speed_mps": 1.25,
                       "start": start})
    data["agents"] = agents
    data["incident"] = incident
    return data
