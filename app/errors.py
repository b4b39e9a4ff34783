"""The errors `main()` turns into one line on stderr and a non-zero exit."""

from __future__ import annotations

from app.config import ConfigError
from devices.errors import DeviceError
from mapping.errors import MappingError

#: Every error a user can cause with bad input, a bad config or a failing device.
KNOWN_ERRORS: tuple[type[BaseException], ...] = (ConfigError, DeviceError, MappingError)
