"""Servo gripper holding one sensor robot, with ArduPilot's messages and actuation time.

A release prints "Gripper load releasing" at once and "Gripper load released" after the
servo actuation time (0.5 s of vehicle time); only then has the load left the drone.
Grabbing prints "Gripper load grabbing" / "Gripper load grabbed" the same way. Releasing an
empty gripper moves the servo and says so, but prints no "load released" line and drops
nothing, so a GCS that trusts the ArduPilot lines never sees a phantom drop.
"""

from __future__ import annotations

from dataclasses import dataclass

ACTUATION_S = 0.5


@dataclass
class GripperEvent:
    """Something that happened at `t`: a line to print, and whether the load just left."""

    t: float
    text: str
    dropped: bool = False
    severity: int = 6  # MAV_SEVERITY_INFO


class Gripper:
    def __init__(self, *, enabled: bool, loaded: bool, grab_pwm: int, release_pwm: int,
                 neutral_pwm: int) -> None:
        self.enabled = enabled
        self.loaded = loaded and enabled
        self.grab_pwm = grab_pwm
        self.release_pwm = release_pwm
        self.pwm = grab_pwm if self.loaded else neutral_pwm
        self._pending: list[GripperEvent] = []
        self._releasing = False

    def release(self, t: float) -> list[GripperEvent]:
        """Start a release; returns the lines to print now."""
        self.pwm = self.release_pwm
        if not self.loaded:
            # A WARNING: the operator must see that this sortie drops nothing.
            return [GripperEvent(t, "Gripper: no load to release", severity=4)]
        if self._releasing:
            return []
        self._releasing = True
        self._pending.append(GripperEvent(t + ACTUATION_S, "Gripper load released", True))
        return [GripperEvent(t, "Gripper load releasing")]

    def grab(self, t: float) -> list[GripperEvent]:
        self.pwm = self.grab_pwm
        self._pending.append(GripperEvent(t + ACTUATION_S, "Gripper load grabbed"))
        return [GripperEvent(t, "Gripper load grabbing")]

    @property
    def releasing(self) -> bool:
        """A release started and the load has not left yet."""
        return self._releasing

    def next_event_time(self) -> float | None:
        return min((e.t for e in self._pending), default=None)

    def update(self, t: float) -> list[GripperEvent]:
        """Events whose time has come, in order; the load leaves on the released one."""
        due = sorted((e for e in self._pending if e.t <= t), key=lambda e: e.t)
        if not due:
            return []
        self._pending = [e for e in self._pending if e.t > t]
        for e in due:
            if e.dropped:
                self._releasing = False
                e.dropped = self.loaded
                self.loaded = False
        return due
