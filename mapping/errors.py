"""Errors raised by the mapping layer."""

from __future__ import annotations


class MappingError(ValueError):
    """Base of every error raised by `mapping`: a bad parameter or input array."""
