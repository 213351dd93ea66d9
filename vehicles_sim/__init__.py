"""SITL-style simulated vehicles: MAVLink drones (ArduCopter dialect) and Zenoh ground robots."""
