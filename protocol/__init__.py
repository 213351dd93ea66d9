"""The wire: what the GCS and the vehicles agree on and neither owns.

- `protocol.mavlink`: the one place that turns MAVLink 2 on before pymavlink is imported;
  every module that speaks MAVLink imports pymavlink through it.
- `protocol.ground`: the ground robots' Zenoh keys and JSON payloads, with their validation.
- `protocol.zenoh_session`: Zenoh session configurations (loopback default, user endpoints
  and JSON5 files) and opening a session from them.

`gcs` and `vehicles_sim` both import this package; it imports neither.
"""
