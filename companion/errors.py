"""The companion's error types: one base, one subclass per concern.

Every message names what was wrong (the file and field, the command and the
autopilot's answer), so that the command line can print it as its one-line
reason. The wire's errors (a malformed endpoint or key file, a link that cannot
open or fails, a Zenoh session that cannot start) are :mod:`mavwire.errors`'.
"""

from __future__ import annotations


class CompanionError(Exception):
    """Base of every error the companion reports to its user."""


class InputError(CompanionError, ValueError):
    """Bad input from the user: an endpoint string, a mission file, an option."""


class SessionError(CompanionError):
    """The autopilot did not answer, refused a command or behaved unexpectedly."""


class FlightAborted(CompanionError):
    """The mission was stopped before completion; ``reason`` says why.

    ``landed`` tells whether the companion brought the vehicle down (True) or
    stopped commanding it at once, leaving it to the autopilot (False).
    """

    def __init__(self, reason: str, landed: bool) -> None:
        super().__init__(reason)
        self.reason = reason
        self.landed = landed
