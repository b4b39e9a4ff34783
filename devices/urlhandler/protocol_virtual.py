"""pyserial handler for `virtual://OBJECT?options`: a serial port wired to an in-process virtual Liberty.

Options: speed, seed, moving (0/1), contact (0/1), reference (station, 0 = none; 4 by default
when moving), stations (1,2,3), noise (cm), faults (garbage,truncate,gaps,drop,flags[=value]),
banner (0/1), model (standard, hst: the frame tag of its binary output), tilt (table tilt, degrees),
tilt_axis (its azimuth, degrees), touch (0/1: a fingertip touches the table instead of exploring),
unit (a name: reopening the same unit reaches the same device, state kept).
"""

from __future__ import annotations

import threading
import time
import urllib.parse
from typing import Any

from serial.serialutil import PortNotOpenError, SerialException

from devices.errors import DeviceError
from devices.urlhandler.lineless import LinelessSerial
from devices.virtual.device import Faults, VirtualLiberty

_UNITS: dict[str, VirtualLiberty] = {}
_UNITS_LOCK = threading.Lock()
_POLL_S = 0.05  # a blocked read re-checks cancel/close this often


def _flag(name: str, value: str) -> bool:
    v = value.strip().lower()
    if v in ("1", "true", "yes", "on", ""):
        return True
    if v in ("0", "false", "no", "off"):
        return False
    raise ValueError(f"option {name}={value!r}, expected 0 or 1")


def parse_url(url: str) -> tuple[dict[str, Any], str | None]:
    """`virtual://bottle?speed=10&seed=0&moving=1` -> (VirtualLiberty keyword arguments, unit name)."""
    parts = urllib.parse.urlsplit(url)
    if parts.scheme.lower() != "virtual":
        raise ValueError(f"URL {url!r} does not start with virtual://")
    kw: dict[str, Any] = {"object_name": parts.netloc or parts.path.strip("/") or "bottle"}
    unit: str | None = None
    reference: int | None = None
    for name, values in urllib.parse.parse_qs(parts.query, keep_blank_values=True).items():
        value = values[-1]
        try:
            if name == "speed":
                kw["speed"] = float(value)
            elif name == "seed":
                kw["seed"] = int(value)
            elif name == "noise":
                kw["noise_cm"] = float(value)
            elif name in ("moving", "contact", "banner"):
                kw[name] = _flag(name, value)
            elif name == "glove":
                kw["glove_offset_cm"] = float(value)
            elif name == "pivot":
                kw["pivot_station"] = int(value)
            elif name == "pivot_deg":
                kw["pivot_rocking_deg"] = float(value)
            elif name == "stylus":
                kw["stylus_station"] = int(value)
            elif name == "tilt":
                kw["table_tilt_deg"] = float(value)
            elif name == "tilt_axis":
                kw["table_tilt_axis_deg"] = float(value)
            elif name == "touch":
                kw["touch_table"] = _flag(name, value)
            elif name == "reference":
                reference = int(value)
            elif name == "stations":
                kw["stations"] = tuple(int(s) for s in value.split(",") if s.strip())
            elif name == "faults":
                kw["faults"] = Faults.parse(value)
            elif name == "model":
                kw["model"] = value
            elif name == "unit":
                unit = value
            else:
                raise ValueError(f"unknown option {name!r}")
        except (ValueError, DeviceError) as err:
            raise ValueError(
                f"virtual URL {url!r}: option {name}={value!r}: {err}; expected options speed, seed, "
                "noise, moving, contact, banner, reference, stations, glove, pivot, pivot_deg, stylus, "
                "tilt, tilt_axis, touch, faults, model, unit"
            ) from None
    if reference is None and kw.get("moving"):
        reference = 4
    kw["reference_station"] = reference or None
    return kw, unit


class Serial(LinelessSerial):
    """A pyserial port whose far end is a `VirtualLiberty` (see the module docstring for options).

    `.device` is the unit (ground truth for tests). With the drop fault, reads and writes raise
    `SerialException` once the connection has lived `drop_after_s` simulated seconds.
    """

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self.device: VirtualLiberty | None = None
        self._opened_at_s = 0.0
        self._cancel = threading.Event()
        super().__init__(*args, **kwargs)

    def open(self) -> None:
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        try:
            kw, unit = parse_url(str(self._port))
            if unit is None:
                self.device = VirtualLiberty(**kw)
            else:
                with _UNITS_LOCK:
                    if unit not in _UNITS:
                        _UNITS[unit] = VirtualLiberty(**kw)
                    self.device = _UNITS[unit]
        except (ValueError, DeviceError) as err:
            raise SerialException(str(err)) from err
        self._opened_at_s = self.device.sim_time_s()
        self._cancel.clear()
        self.is_open = True

    def close(self) -> None:
        self._cancel.set()
        self.is_open = False

    def _reconfigure_port(self) -> None:
        """Serial settings mean nothing to the virtual unit (as for pyserial's loop://)."""

    def _dev(self) -> VirtualLiberty:
        if not self.is_open or self.device is None:
            raise PortNotOpenError()
        dev = self.device
        drop = dev.faults.drop_after_s
        if drop is not None and dev.sim_time_s() - self._opened_at_s >= drop:
            raise SerialException(f"virtual Liberty link dropped after {drop:g} simulated s (drop fault)")
        return dev

    @property
    def in_waiting(self) -> int:
        return self._dev().pending()

    def read(self, size: int = 1) -> bytes:
        dev = self._dev()
        data = bytearray()
        deadline = None if self._timeout is None else time.monotonic() + self._timeout
        self._cancel.clear()
        while len(data) < size and self.is_open:
            remaining = None if deadline is None else max(0.0, deadline - time.monotonic())
            wait = _POLL_S if remaining is None else min(remaining, _POLL_S)
            data += dev.read(size - len(data), timeout_s=wait)
            if (remaining is not None and remaining <= 0) or self._cancel.is_set():
                break
            dev = self._dev()
        return bytes(data)

    def write(self, data: bytes | bytearray | memoryview) -> int:
        return self._dev().write(bytes(data))

    def reset_input_buffer(self) -> None:
        self._dev().discard_output()

    def reset_output_buffer(self) -> None:
        self._dev()  # writes reach the unit at once: nothing is ever waiting to go out

    @property
    def out_waiting(self) -> int:
        self._dev()
        return 0

    def cancel_read(self) -> None:
        self._cancel.set()

    def cancel_write(self) -> None:
        """Writes never block."""
