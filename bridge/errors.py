"""Errors the bridge raises on purpose, each carrying the data an operator needs."""

from __future__ import annotations

from planner.errors import SwarmcoverError

__all__ = [
    "SwarmcoverError",
    "ConfigError",
    "GeographyError",
    "LinkTimeoutError",
    "CommandRejectedError",
    "PreflightError",
    "LandingError",
]

#: Exit status for usage and configuration errors (nothing was armed or commanded).
EXIT_USAGE = 2
#: Exit status for a mission that started but was stopped by a refusal or a failed check.
EXIT_MISSION_FAILED = 1


class ConfigError(SwarmcoverError):
    """A mission file or command-line value is wrong.

    `field` is the dotted path of the offending key (``swarms[1].radius_m``), `reason` says why.
    """

    def __init__(self, field: str, reason: str) -> None:
        self.field = field
        self.reason = reason
        super().__init__(f"{field}: {reason}")


class GeographyError(SwarmcoverError):
    """A coordinate is out of range or a frame conversion is impossible."""


class LinkTimeoutError(SwarmcoverError):
    """A MAVLink peer did not answer within the bounded wait and retries."""

    def __init__(self, what: str, timeout_s: float) -> None:
        self.what = what
        self.timeout_s = timeout_s
        super().__init__(f"no answer for {what} within {timeout_s:.1f} s")


class CommandRejectedError(SwarmcoverError):
    """A vehicle refused a command (COMMAND_ACK result other than accepted)."""

    def __init__(self, vehicle: str, command: str, result: str) -> None:
        self.vehicle = vehicle
        self.command = command
        self.result = result
        super().__init__(f"{vehicle} refused {command}: {result}")


class PreflightError(SwarmcoverError):
    """A preflight check failed; nothing was armed."""


class LandingError(SwarmcoverError):
    """Landing at the end was asked for and some vehicles did not land: `vehicles` maps each
    one's name to why (a refused or unanswered HOLD or LAND, or no touchdown in time). Each is
    left in its autopilot's HOLD or LAND mode; nothing more is commanded."""

    def __init__(self, vehicles: dict[str, str]) -> None:
        self.vehicles = dict(vehicles)
        listed = "; ".join(f"{name}: {why}" for name, why in sorted(self.vehicles.items()))
        super().__init__(f"{len(self.vehicles)} vehicle(s) did not land: {listed}")
