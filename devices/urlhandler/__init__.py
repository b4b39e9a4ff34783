"""pyserial URL handlers of our own: `virtual://` opens an in-process virtual Liberty, `liberty-usb://`
a Liberty on USB (a bulk device, through pyusb and libusb).

Call `register()` once (it is idempotent) before `serial.serial_for_url("virtual://bottle")`.
"""

from __future__ import annotations

import importlib
import sys

import serial

PACKAGE = "devices.urlhandler"
#: URL schemes whose names are no Python identifiers, and the module that handles each: pyserial
#: imports `<package>.protocol_<scheme>`, which an alias in sys.modules answers
ALIASES = {"liberty-usb": "devices.urlhandler.liberty_usb"}


def register() -> None:
    """Let `serial.serial_for_url` find our handlers (adds this package to pyserial's search list)."""
    if PACKAGE not in serial.protocol_handler_packages:
        serial.protocol_handler_packages.append(PACKAGE)
    for scheme, module in ALIASES.items():
        name = f"{PACKAGE}.protocol_{scheme}"
        if name not in sys.modules:
            try:
                sys.modules[name] = importlib.import_module(module)
            except ImportError as err:  # pyusb missing: the scheme stays unknown to pyserial
                sys.modules.pop(name, None)
                import logging

                logging.getLogger(__name__).debug("%s:// unavailable: %s", scheme, err)
