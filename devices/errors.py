"""Errors raised by the device layer; messages name the bad value and what was expected."""

from __future__ import annotations


class DeviceError(Exception):
    """Base of every error raised by `devices`."""


class ProtocolError(DeviceError):
    """Bytes or replies that do not follow the Liberty protocol."""


class LinkError(DeviceError):
    """The link to the device failed: port cannot open, connection dropped, read timed out."""


class ConfigurationError(DeviceError):
    """A device configuration that cannot work (unknown station, a link too slow for the rate...)."""


class RecordingError(DeviceError):
    """A recording (samples CSV, session directory, raw capture) that cannot be read or written."""
