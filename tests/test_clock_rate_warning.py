"""The clock-rate warning judges a vehicle's clock, not its start-up.

ArduCopter SITL at 1x, connected from power-up on a loaded machine, advanced 0.3 s of its
time in the first wall second and then 1 s per second (0.99x over the run): the GCS warned
"runs its clock at 0.60x". A clock that really is off --speedup is still named. The link's
own ClockEstimate fed the measured time lines: no sockets.
"""

from __future__ import annotations

from collections.abc import Callable

from gcs.mavlink.inbox import ClockEstimate
from gcs.modules.flight_watch import clock_rate_off

TICK_S = 0.1  # wall seconds between messages (and between the GCS's ticks)


def _first_warning(vehicle_time: Callable[[float], float], speedup: float,
                   wall_s: float) -> float | None:
    """The wall second at which the warning is first due, or None."""
    clock = ClockEstimate()
    for i in range(int(wall_s / TICK_S) + 1):
        wall = i * TICK_S
        rate = clock.update(wall, round(vehicle_time(wall) * 1000))
        if clock_rate_off(rate, speedup, wall):
            return wall
    return None


def _sitl_power_up(wall: float) -> float:
    """Measured on ArduCopter SITL at 1x: 0.3 s in the first wall second, then real time."""
    start = 95.89
    return start + 0.3 * wall if wall < 1.0 else start + 0.3 + (wall - 1.0)


def test_a_start_up_stall_is_not_a_wrong_clock() -> None:
    assert _first_warning(_sitl_power_up, speedup=1.0, wall_s=60.0) is None


def test_a_clock_at_twice_the_speedup_is_named_at_1x_and_at_20x() -> None:
    at_1x = _first_warning(lambda w: 2.0 * w, speedup=1.0, wall_s=60.0)
    assert at_1x is not None and 10.0 <= at_1x <= 10.5
    at_20x = _first_warning(lambda w: 40.0 * w, speedup=20.0, wall_s=10.0)
    assert at_20x is not None and at_20x <= 1.1  # the 5 s end-to-end run still sees it


def test_a_clock_at_the_speedup_is_never_named() -> None:
    assert _first_warning(lambda w: 10.0 * w, speedup=10.0, wall_s=30.0) is None
