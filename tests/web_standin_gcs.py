"""`gcs` with a stand-in operator, for the live map's browser test until gcs/operator.py lands.

Run as `python tests/web_standin_gcs.py plan ...` (the arguments of `gcs`). Where the run has
no operator module (ctx.operator is None), this puts one in that really commands the
simulated drones over MAVLink, as the real one does: a mode change per command, acked by
the autopilot and confirmed by its HEARTBEAT.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from gcs import run  # noqa: E402
from gcs.cli import main  # noqa: E402

MODES = {"hold": "LOITER", "resume": "AUTO", "rtl": "RTL", "land": "LAND", "abort": "LAND"}


class StandInOperator:
    def __init__(self, ctx: Any) -> None:
        self.ctx = ctx

    def execute(self, command: str, vehicle: str | None) -> list[dict[str, Any]]:
        results = []
        for track in list(self.ctx.drones):
            if vehicle is not None and track.name != vehicle:
                continue
            try:
                ack = track.vehicle.commands.set_mode(MODES[command])
                acked, detail = ack.accepted, ack.name
            except Exception as exc:  # the vehicle's refusal, reported like the real one
                acked, detail = False, str(exc)
            self.ctx.emit("operator_command", track.name, command=command, acked=acked,
                          message=f"{command} ({MODES[command]}): {detail}")
            results.append({"vehicle": track.name, "command": command, "acked": acked,
                            "detail": detail})
        return results


_init = run.LiveRun.__init__


def _init_with_operator(self: Any, *args: Any, **kwargs: Any) -> None:
    _init(self, *args, **kwargs)
    if self.ctx.operator is None:
        self.ctx.operator = StandInOperator(self.ctx)


run.LiveRun.__init__ = _init_with_operator  # type: ignore[method-assign]

if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
