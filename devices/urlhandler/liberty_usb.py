"""pyserial handler for `liberty-usb://`: a Polhemus Liberty on USB, which is a bulk device, not a tty.

URL forms: `liberty-usb://` (the first unit found), `liberty-usb://SERIAL` (the unit with this USB
serial number), `liberty-usb://BUS:ADDRESS` (e.g. `liberty-usb://1:7`, as `lsusb` prints them).
Options: `?product=0xff12` (only that product), `?backend=NAME` (a pyusb backend registered with
`register_backend`, e.g. the virtual units of `devices.urlhandler.usb_virtual`).

The Liberty HS (vendor 0x0F44, product 0xFF20, bulk endpoints 0x04 out / 0x88 in) and the legacy
Liberty (0xFF12, 0x02 / 0x82) are reached through pyusb and the libusb shared library shipped by the
`libusb-package` wheel (no system install). Endpoints are read from the interface descriptor; the
section 1 addresses are the fallback. The same commands and records travel as over RS-232: the driver
above the URL does not know the difference. A pulled cable is a `SerialException` on the next read or
write (the driver's `LinkError`), so the acquisition thread reconnects when the unit is back.
"""

from __future__ import annotations

import array
import contextlib
import errno
import logging
import re
import threading
import time
import urllib.parse
from dataclasses import dataclass
from typing import Any

import usb.core
import usb.util
from serial.serialutil import PortNotOpenError, SerialException

from devices.urlhandler.lineless import LinelessSerial

log = logging.getLogger(__name__)

VENDOR = 0x0F44
#: product id -> (name, bulk OUT, bulk IN) (liberty-protocol.md, section 1)
PRODUCTS: dict[int, tuple[str, int, int]] = {
    0xFF20: ("Liberty HS", 0x04, 0x88),
    0xFF12: ("Liberty (legacy USB)", 0x02, 0x82),
}
READ_SIZE = 16384  # bytes asked per bulk IN transfer (a multiple of the 512-byte packet)
WRITE_TIMEOUT_MS = 1000
POLL_MS = 50  # a blocking read re-checks cancel/close this often
_NO_DEVICE_ERRNOS = {errno.ENODEV, errno.EIO, errno.ENXIO, errno.ESHUTDOWN}
_LIBUSB_ERROR_NO_DEVICE = -4
_BUS_ADDRESS = re.compile(r"^(\d+)[:.-](\d+)$")

_BACKENDS: dict[str, Any] = {}
_BACKENDS_LOCK = threading.Lock()


def register_backend(name: str, backend: Any) -> None:
    """Let `liberty-usb://?backend=NAME` use this pyusb backend (tests, the benchmark)."""
    with _BACKENDS_LOCK:
        _BACKENDS[name] = backend


def registered_backend(name: str) -> Any:
    """The backend given to `register_backend` under `name` (a SerialException if none)."""
    with _BACKENDS_LOCK:
        backend = _BACKENDS.get(name)
    if backend is None:
        raise SerialException(f"liberty-usb backend {name!r} is not registered (register_backend)")
    return backend


def unregister_backend(name: str) -> None:
    """Forget a backend given to `register_backend`."""
    with _BACKENDS_LOCK:
        _BACKENDS.pop(name, None)


def libusb_backend() -> Any:
    """pyusb's libusb1 backend over the libusb of the `libusb-package` wheel (or the system's)."""
    try:
        import libusb_package

        backend = libusb_package.get_libusb1_backend()
    except ImportError:
        backend = None
    if backend is None:
        import usb.backend.libusb1

        backend = usb.backend.libusb1.get_backend()
    if backend is None:
        raise SerialException(
            "no libusb found: install the libusb-package wheel (pip install libusb-package)"
        )
    return backend


@dataclass(frozen=True)
class Selector:
    """Which unit a `liberty-usb://` URL names: a serial number, a bus/address, a product, or any."""

    serial: str | None = None
    bus: int | None = None
    address: int | None = None
    product: int | None = None
    backend: str | None = None

    def describe(self) -> str:
        """In words, for error lines."""
        if self.serial:
            return f"serial number {self.serial!r}"
        if self.bus is not None:
            return f"bus {self.bus} address {self.address}"
        return "any"


def parse_url(url: str) -> Selector:
    """`liberty-usb://[SERIAL | BUS:ADDRESS][?product=0xff20&backend=NAME]` -> Selector."""
    scheme, sep, rest = url.partition("://")
    if not sep or scheme.lower() != "liberty-usb":
        raise SerialException(f"URL {url!r} does not start with liberty-usb://")
    where, _, query = rest.partition("?")
    where = urllib.parse.unquote(where.strip("/"))
    serial = bus = address = product = backend = None
    m = _BUS_ADDRESS.match(where)
    if m:
        bus, address = int(m.group(1)), int(m.group(2))
    elif where:
        serial = where
    for name, values in urllib.parse.parse_qs(query, keep_blank_values=True).items():
        value = values[-1]
        if name == "product":
            try:
                product = int(value, 0)
            except ValueError:
                product = -1
            if product not in PRODUCTS:
                raise SerialException(
                    f"liberty-usb URL {url!r}: product={value!r}, expected 0xff20 (Liberty HS) or 0xff12"
                )
        elif name == "backend":
            backend = value
        else:
            raise SerialException(
                f"liberty-usb URL {url!r}: unknown option {name!r}, expected product, backend"
            )
    return Selector(serial, bus, address, product, backend)


@dataclass(frozen=True)
class UsbUnit:
    """A Liberty seen on USB, for `graspmap ports`."""

    url: str
    product: int
    name: str
    bus: int | None
    address: int | None
    serial: str | None


def _serial_number(dev: Any) -> str | None:
    try:
        return usb.util.get_string(dev, dev.iSerialNumber) if dev.iSerialNumber else None
    except (usb.core.USBError, ValueError, NotImplementedError) as err:
        # without access rights (no udev rule) the strings cannot be read
        log.debug("cannot read the serial number of a Liberty on bus %s: %s", dev.bus, err)
        return None


def find_units(selector: Selector | None = None, backend: Any = None) -> list[Any]:
    """pyusb devices of the Liberty family matching `selector`, in bus order."""
    sel = selector or Selector()
    if backend is None:
        backend = _backend_for(sel)
    products = (sel.product,) if sel.product is not None else tuple(PRODUCTS)
    found = usb.core.find(
        find_all=True, idVendor=VENDOR, backend=backend, custom_match=lambda d: d.idProduct in products
    )
    out = []
    for dev in found or ():
        if sel.bus is not None and (dev.bus, dev.address) != (sel.bus, sel.address):
            continue
        if sel.serial is not None and _serial_number(dev) != sel.serial:
            continue
        out.append(dev)
    return sorted(out, key=lambda d: (d.bus or 0, d.address or 0))


def list_units(backend: Any = None) -> list[UsbUnit]:
    """Every Liberty on USB that this process can see (`graspmap ports`)."""
    units = []
    for dev in find_units(Selector(), backend=backend or libusb_backend()):
        serial = _serial_number(dev)
        where = serial if serial else f"{dev.bus}:{dev.address}"
        units.append(
            UsbUnit(
                f"liberty-usb://{where}",
                dev.idProduct,
                PRODUCTS[dev.idProduct][0],
                dev.bus,
                dev.address,
                serial,
            )
        )
    return units


def _backend_for(sel: Selector) -> Any:
    return libusb_backend() if sel.backend is None else registered_backend(sel.backend)


def _is_gone(err: usb.core.USBError) -> bool:
    return err.backend_error_code == _LIBUSB_ERROR_NO_DEVICE or err.errno in _NO_DEVICE_ERRNOS


class Serial(LinelessSerial):
    """A pyserial port on a USB Liberty (see the module docstring for the URL)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        self._dev: Any = None
        self._ep_out = 0
        self._ep_in = 0
        self._rx = bytearray()
        self._buf = array.array("B", bytes(READ_SIZE))
        self._cancel = threading.Event()
        self.unit_name = ""
        super().__init__(*args, **kwargs)

    # --- open / close
    def open(self) -> None:
        if self.is_open:
            raise SerialException("Port is already open.")
        if self._port is None:
            raise SerialException("Port must be configured before it can be used.")
        sel = parse_url(str(self._port))
        try:
            units = find_units(sel)
        except usb.core.USBError as err:
            raise SerialException(f"cannot list USB devices: {err}") from err
        if not units:
            raise SerialException(
                f"no USB Liberty found ({sel.describe()}; vendor 0x0F44, product 0xFF20 or 0xFF12): "
                "is it plugged in and powered? On Linux, a udev rule must give you access "
                "(docs/driver.md)"
            )
        dev = units[0]
        try:
            self._claim(dev)
        except usb.core.USBError as err:
            usb.util.dispose_resources(dev)
            hint = " (no access: add the udev rule of docs/driver.md)" if err.errno == errno.EACCES else ""
            raise SerialException(f"cannot open the USB Liberty on bus {dev.bus}: {err}{hint}") from err
        self._dev = dev
        self._rx.clear()
        self._cancel.clear()
        self.is_open = True
        log.info(
            "USB %s on bus %s address %s: endpoints out 0x%02x, in 0x%02x",
            self.unit_name,
            dev.bus,
            dev.address,
            self._ep_out,
            self._ep_in,
        )

    def _claim(self, dev: Any) -> None:
        name, out_ep, in_ep = PRODUCTS[dev.idProduct]
        self.unit_name = name
        try:
            if dev.is_kernel_driver_active(0):
                dev.detach_kernel_driver(0)  # the legacy unit may be bound to usbserial
        except (NotImplementedError, usb.core.USBError):
            pass
        try:
            dev.set_configuration()
        except usb.core.USBError as err:
            if err.errno != errno.EBUSY:  # already configured (by the kernel): keep it
                raise
        usb.util.claim_interface(dev, 0)
        # the endpoints the descriptor gives; the section 1 addresses if it gives none
        try:
            intf = dev.get_active_configuration()[(0, 0)]
            for ep in intf:
                if usb.util.endpoint_type(ep.bmAttributes) != usb.util.ENDPOINT_TYPE_BULK:
                    continue
                if usb.util.endpoint_direction(ep.bEndpointAddress) == usb.util.ENDPOINT_OUT:
                    out_ep = ep.bEndpointAddress
                else:
                    in_ep = ep.bEndpointAddress
        except (usb.core.USBError, KeyError, IndexError) as err:
            log.info("no endpoint descriptors (%s): using 0x%02x / 0x%02x", err, out_ep, in_ep)
        self._ep_out, self._ep_in = out_ep, in_ep

    def close(self) -> None:
        self._cancel.set()
        dev, self._dev = self._dev, None
        self.is_open = False
        if dev is not None:
            with contextlib.suppress(usb.core.USBError, ValueError):
                usb.util.release_interface(dev, 0)
            usb.util.dispose_resources(dev)

    def _reconfigure_port(self) -> None:
        """Baud rate and framing mean nothing on USB."""

    # --- I/O
    def _device(self) -> Any:
        if not self.is_open or self._dev is None:
            raise PortNotOpenError()
        return self._dev

    def _fill(self, timeout_ms: int) -> None:
        """One bulk IN transfer into the receive buffer (nothing on a timeout)."""
        dev = self._device()
        try:
            n = dev.read(self._ep_in, self._buf, max(1, timeout_ms))
        except usb.core.USBTimeoutError:
            return
        except usb.core.USBError as err:
            gone = "unplugged" if _is_gone(err) else "failed"
            raise SerialException(f"USB {self.unit_name} {gone}: {err}") from err
        self._rx += self._buf[:n].tobytes()

    @property
    def in_waiting(self) -> int:
        if not self._rx:
            self._fill(1)
        return len(self._rx)

    def read(self, size: int = 1) -> bytes:
        self._device()
        deadline = None if self._timeout is None else time.monotonic() + self._timeout
        self._cancel.clear()
        while len(self._rx) < size:
            if deadline is None:
                wait_ms = POLL_MS
            else:
                left = deadline - time.monotonic()
                if left <= 0 and self._rx:
                    break
                wait_ms = 1 if left <= 0 else min(POLL_MS, int(left * 1000) + 1)
            self._fill(wait_ms)
            if self._cancel.is_set() or (deadline is not None and time.monotonic() >= deadline):
                break
        out = bytes(self._rx[:size])
        del self._rx[:size]
        return out

    def write(self, data: bytes | bytearray | memoryview) -> int:
        dev = self._device()
        try:
            return int(dev.write(self._ep_out, bytes(data), WRITE_TIMEOUT_MS))
        except usb.core.USBError as err:
            gone = "unplugged" if _is_gone(err) else "failed"
            raise SerialException(f"USB {self.unit_name} {gone} while writing: {err}") from err

    def reset_input_buffer(self) -> None:
        self._rx.clear()

    def reset_output_buffer(self) -> None:
        """Bulk writes are sent at once: nothing waits to go out."""

    @property
    def out_waiting(self) -> int:
        return 0

    def cancel_read(self) -> None:
        self._cancel.set()

    def cancel_write(self) -> None:
        """Writes are bounded by WRITE_TIMEOUT_MS."""
