"""A pyusb backend of our own whose devices are virtual Liberty units on USB (no hardware, no libusb).

Bulk OUT transfers go to a `VirtualLiberty`'s protocol engine as host bytes, bulk IN transfers return
what it sends; descriptors say vendor 0x0F44 and product 0xFF20 (Liberty HS, endpoints 0x04 / 0x88) or
0xFF12 (the legacy Liberty, 0x02 / 0x82). `unplug()` and `plug()` pull and replug the cable: a pulled
unit disappears from enumeration and its open handles fail with LIBUSB_ERROR_NO_DEVICE, as libusb's do.
Register one with `devices.urlhandler.liberty_usb.register_backend(NAME, backend)` and open
`liberty-usb://?backend=NAME`.
"""

from __future__ import annotations

import array
import errno
import threading
from dataclasses import dataclass, field
from types import SimpleNamespace
from typing import Any, Protocol

import usb.core
from usb.backend import IBackend

from devices.virtual.device import VirtualLiberty

VENDOR = 0x0F44
#: product id -> (bulk OUT, bulk IN) endpoint addresses (liberty-protocol.md, section 1)
ENDPOINTS: dict[int, tuple[int, int]] = {0xFF20: (0x04, 0x88), 0xFF12: (0x02, 0x82)}
_LIBUSB_ERROR_NO_DEVICE = -4
_LIBUSB_ERROR_TIMEOUT = -7
_STRINGS = {1: "Polhemus", 2: "Liberty"}  # iManufacturer, iProduct; 3 is the serial number
_BULK = 0x02
_PACKET = 512  # high-speed bulk wMaxPacketSize


class Engine(Protocol):
    """The device side of the wire: `VirtualLiberty`, or anything with its write/read."""

    def write(self, data: bytes) -> int: ...
    def read(self, max_bytes: int = 65536, timeout_s: float | None = 0.0) -> bytes: ...


class Firehose:
    """An engine that ignores commands and always has `block` ready: the handler's ceiling."""

    def __init__(self, block: bytes) -> None:
        self.block = bytes(block)

    def write(self, data: bytes) -> int:
        return len(data)

    def read(self, max_bytes: int = 65536, timeout_s: float | None = 0.0) -> bytes:
        return self.block[:max_bytes]


@dataclass
class VirtualUsbUnit:
    """One virtual unit on the bus: its protocol engine, serial number, product and bus address."""

    device: VirtualLiberty | Engine
    serial: str = "VL0001"
    product: int = 0xFF20
    bus: int = 1
    address: int = 5
    plugged: bool = True
    #: counters: bulk IN transfers and bytes, bulk OUT bytes
    stats: dict[str, int] = field(default_factory=lambda: {"reads": 0, "in_bytes": 0, "out_bytes": 0})


class _Handle:
    def __init__(self, unit: VirtualUsbUnit) -> None:
        self.unit = unit


def _no_device() -> usb.core.USBError:
    return usb.core.USBError(
        "No such device (it may have been disconnected)", _LIBUSB_ERROR_NO_DEVICE, errno.ENODEV
    )


class VirtualUsbBackend(IBackend):
    """pyusb backend over `units` (see the module docstring); thread-safe like libusb's."""

    def __init__(self, units: list[VirtualUsbUnit]) -> None:
        self.units = list(units)
        self._lock = threading.Lock()

    # --- the cable
    def unplug(self, unit: VirtualUsbUnit) -> None:
        """Pull the cable: the unit vanishes from the bus; open handles fail with NO_DEVICE."""
        with self._lock:
            unit.plugged = False

    def plug(self, unit: VirtualUsbUnit) -> None:
        """Plug it back (the unit kept running: same state, a new bus address like a real replug)."""
        with self._lock:
            unit.plugged = True
            unit.address += 1

    def _live(self, handle: _Handle) -> VirtualUsbUnit:
        if not handle.unit.plugged:
            raise _no_device()
        return handle.unit

    # --- enumeration and descriptors
    def enumerate_devices(self) -> Any:
        with self._lock:
            return [u for u in self.units if u.plugged]

    def get_device_descriptor(self, dev: VirtualUsbUnit) -> Any:
        return SimpleNamespace(
            bLength=18,
            bDescriptorType=1,
            bcdUSB=0x0200,
            bDeviceClass=0xFF,
            bDeviceSubClass=0,
            bDeviceProtocol=0,
            bMaxPacketSize0=64,
            idVendor=VENDOR,
            idProduct=dev.product,
            bcdDevice=0x0100,
            iManufacturer=1,
            iProduct=2,
            iSerialNumber=3,
            bNumConfigurations=1,
            address=dev.address,
            bus=dev.bus,
            port_number=1,
            port_numbers=(1,),
            speed=3,  # high speed
        )

    def get_configuration_descriptor(self, dev: VirtualUsbUnit, config: int) -> Any:
        return SimpleNamespace(
            bLength=9,
            bDescriptorType=2,
            wTotalLength=32,
            bNumInterfaces=1,
            bConfigurationValue=1,
            iConfiguration=0,
            bmAttributes=0xC0,
            bMaxPower=0,
            extra_descriptors=[],
        )

    def get_interface_descriptor(self, dev: VirtualUsbUnit, intf: int, alt: int, config: int) -> Any:
        if intf != 0 or alt != 0:
            raise IndexError(f"no interface {intf} alt {alt}")
        return SimpleNamespace(
            bLength=9,
            bDescriptorType=4,
            bInterfaceNumber=0,
            bAlternateSetting=0,
            bNumEndpoints=2,
            bInterfaceClass=0xFF,
            bInterfaceSubClass=0,
            bInterfaceProtocol=0,
            iInterface=0,
            extra_descriptors=[],
        )

    def get_endpoint_descriptor(self, dev: VirtualUsbUnit, ep: int, intf: int, alt: int, config: int) -> Any:
        if ep not in (0, 1):
            raise IndexError(f"no endpoint {ep}")
        return SimpleNamespace(
            bLength=7,
            bDescriptorType=5,
            bEndpointAddress=ENDPOINTS[dev.product][ep],
            bmAttributes=_BULK,
            wMaxPacketSize=_PACKET,
            bInterval=0,
            bRefresh=0,
            bSynchAddress=0,
            extra_descriptors=[],
        )

    # --- handles
    def open_device(self, dev: VirtualUsbUnit) -> _Handle:
        if not dev.plugged:
            raise _no_device()
        return _Handle(dev)

    def close_device(self, dev_handle: _Handle) -> None:
        """Nothing to release."""

    def set_configuration(self, dev_handle: _Handle, config_value: int) -> None:
        self._live(dev_handle)

    def get_configuration(self, dev_handle: _Handle) -> int:
        self._live(dev_handle)
        return 1

    def set_interface_altsetting(self, dev_handle: _Handle, intf: int, altsetting: int) -> None:
        self._live(dev_handle)

    def claim_interface(self, dev_handle: _Handle, intf: int) -> None:
        self._live(dev_handle)

    def release_interface(self, dev_handle: _Handle, intf: int) -> None:
        """Releasing a pulled unit's interface is not an error (libusb ignores it too)."""

    def is_kernel_driver_active(self, dev_handle: _Handle, intf: int) -> bool:
        return False

    def detach_kernel_driver(self, dev_handle: _Handle, intf: int) -> None:
        """No kernel driver binds a virtual unit."""

    def clear_halt(self, dev_handle: _Handle, ep: int) -> None:
        self._live(dev_handle)

    # --- transfers
    def bulk_write(self, dev_handle: _Handle, ep: int, intf: int, data: array.array, timeout: int) -> int:
        unit = self._live(dev_handle)
        if ep != ENDPOINTS[unit.product][0]:
            raise usb.core.USBError(
                f"bulk write to endpoint 0x{ep:02x}, not the OUT endpoint", -9, errno.EPIPE
            )
        raw = data.tobytes()
        unit.device.write(raw)
        unit.stats["out_bytes"] += len(raw)
        return len(raw)

    def bulk_read(self, dev_handle: _Handle, ep: int, intf: int, buff: array.array, timeout: int) -> int:
        unit = self._live(dev_handle)
        if ep != ENDPOINTS[unit.product][1]:
            raise usb.core.USBError(
                f"bulk read from endpoint 0x{ep:02x}, not the IN endpoint", -9, errno.EPIPE
            )
        # libusb's timeout 0 waits forever; a bounded wait keeps an unplug noticed
        chunk = unit.device.read(len(buff), timeout_s=(timeout or 1000) / 1000.0)
        self._live(dev_handle)  # pulled while waiting
        if not chunk:
            raise usb.core.USBTimeoutError("Operation timed out", _LIBUSB_ERROR_TIMEOUT, errno.ETIMEDOUT)
        buff[: len(chunk)] = array.array("B", chunk)
        unit.stats["reads"] += 1
        unit.stats["in_bytes"] += len(chunk)
        return len(chunk)

    def ctrl_transfer(
        self,
        dev_handle: _Handle,
        # pyusb's parameter names
        bmRequestType: int,
        bRequest: int,
        wValue: int,
        wIndex: int,
        data: array.array,
        timeout: int,
    ) -> int:
        """GET_DESCRIPTOR of strings (language ids, manufacturer, product, serial number) only."""
        unit = self._live(dev_handle)
        if bmRequestType != 0x80 or bRequest != 6 or wValue >> 8 != 3:
            raise usb.core.USBError("request not supported by the virtual unit", -9, errno.EPIPE)
        index = wValue & 0xFF
        if index == 0:
            body = (0x0409).to_bytes(2, "little")
        else:
            body = (_STRINGS.get(index) or unit.serial).encode("utf-16-le")
        desc = bytes([2 + len(body), 3]) + body
        n = min(len(desc), len(data))
        data[:n] = array.array("B", desc[:n])
        return n
