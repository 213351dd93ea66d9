"""MAVLink 2 for everyone: import pymavlink through here, never directly.

pymavlink reads MAVLINK20 once, when its dialect module is first imported, and otherwise
speaks MAVLink 1 silently (no signing, no extensions). Setting it here, in the one module
every MAVLink speaker imports first, makes the order of imports irrelevant.

    from protocol.mavlink import mavlink, mavutil

`mavlink` is the ArduPilotMega dialect (a superset of common.xml) at wire version 2.0.
"""

from __future__ import annotations

import os

os.environ["MAVLINK20"] = "1"

from pymavlink import mavutil  # noqa: E402
from pymavlink.dialects.v20 import ardupilotmega as mavlink  # noqa: E402

if mavutil.mavlink.WIRE_PROTOCOL_VERSION != "2.0":
    # pymavlink was imported by someone else before this module: reload the dialect as v2.
    mavutil.set_dialect(mavutil.current_dialect)

__all__ = ["mavlink", "mavutil"]
