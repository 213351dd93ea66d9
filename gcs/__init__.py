"""Ground-control station: MAVLink drones, Zenoh ground robots, the live two-layer run."""
