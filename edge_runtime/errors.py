"""The edge runtime's exception tree (python-can's shape: one base, a few specific kinds).

Bad arguments are ``ValueError`` (``ConfigError`` is one); trouble with a link is a
``TransportError``; a port that is not there at start-up is ``PortNotFound``, which the CLI
maps to its own exit code. Decode errors of received bytes are never raised: they are values
(``firmware_protocol.DecodeError``) counted by the receive stage.
"""

from __future__ import annotations

__all__ = ["EdgeError", "ConfigError", "TransportError", "PortNotFound", "LinkLost"]


class EdgeError(Exception):
    """Base of every error edge_runtime defines."""


class ConfigError(EdgeError, ValueError):
    """A setting or a bundle that this runtime cannot run with; the message names it."""


class TransportError(EdgeError):
    """Opening or using a link failed; the message names the link and what was being done."""


class PortNotFound(TransportError):
    """The serial device or CAN channel named at start-up does not exist."""


class LinkLost(TransportError):
    """An open link went away (device unplugged, peer closed); the runner reconnects."""
