"""The error types of the wire layer: one base, one subclass per concern.

Every message names what was wrong (the endpoint, the key file, the Zenoh
endpoint or file), so that a command line can print it as its one-line reason.
"""

from __future__ import annotations


class WireError(Exception):
    """Base of every error :mod:`mavwire` raises."""


class WireInputError(WireError, ValueError):
    """Bad input from the user: an endpoint string, a signing key file."""


class LinkError(WireError):
    """A transport could not be opened or failed while in use."""


class TelemetryError(WireError, RuntimeError):
    """A Zenoh session cannot be configured or opened; the message says why."""
