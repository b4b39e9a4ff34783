"""`graspmap ports`: the serial ports and the USB Liberty units this machine can see, as URLs for
`graspmap live --port`."""

from __future__ import annotations

import argparse
from typing import Any


def add_parser(subparsers: Any) -> None:
    """Register `ports`."""
    p = subparsers.add_parser(
        "ports",
        help="list serial ports and USB Liberty units",
        description="List the serial ports (RS-232, USB-serial adapters) and the Polhemus Liberty "
        "units on USB (vendor 0x0F44: Liberty HS 0xFF20, legacy 0xFF12) this machine can see, "
        "each with the URL to give `graspmap live --port`.",
    )
    # a pyusb backend registered by name (devices.urlhandler.liberty_usb.register_backend): tests
    p.add_argument("--usb-backend", help=argparse.SUPPRESS)
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """Print both lists; a USB stack that cannot be reached is one line, not an error."""
    from serial.tools import list_ports

    print("serial ports:")
    ports = sorted(list_ports.comports(), key=lambda p: p.device)
    for p in ports:
        detail = ", ".join(x for x in (p.description, p.hwid) if x and x != "n/a")
        print(f"  {p.device}" + (f"  ({detail})" if detail else ""))
    if not ports:
        print("  none")
    print("USB Liberty units:")
    try:
        from serial.serialutil import SerialException

        from devices.urlhandler import liberty_usb
    except ImportError as err:
        print(f"  cannot look: {err} (pip install pyusb libusb-package)")
        return 0
    try:
        backend = None
        if args.usb_backend:
            backend = liberty_usb.registered_backend(args.usb_backend)
        units = liberty_usb.list_units(backend)
    except (SerialException, OSError) as err:
        print(f"  cannot look: {err}")
        return 0
    for u in units:
        serial = f", serial number {u.serial}" if u.serial else ", serial number unreadable (udev rule?)"
        print(f"  {u.url}  ({u.name}, product 0x{u.product:04X}, bus {u.bus} address {u.address}{serial})")
    if not units:
        print("  none (on Linux without the udev rule of docs/driver.md, units may be invisible)")
    return 0
