"""pyserial URL handlers of our own: `virtual://` opens an in-process virtual Liberty.

Call `register()` once (it is idempotent) before `serial.serial_for_url("virtual://bottle")`.
"""

from __future__ import annotations

import serial

PACKAGE = "devices.urlhandler"


def register() -> None:
    """Let `serial.serial_for_url` find our handlers (adds this package to pyserial's search list)."""
    if PACKAGE not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(PACKAGE)
