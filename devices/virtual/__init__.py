"""The virtual Liberty: known objects, a hand exploring them, and a device that speaks the protocol.

Reach it in-process (`VirtualLiberty`, or the `virtual://` pyserial URL) or over TCP
(`VirtualLibertyServer`, `socket://127.0.0.1:PORT`).
"""

from devices.virtual.device import BANNER, DeviceStats, Faults, VirtualLiberty
from devices.virtual.hand import Exploration, ObjectMotion, exploration, sample
from devices.virtual.objects import OBJECTS, KnownObject, get_object
from devices.virtual.server import VirtualLibertyServer

__all__ = [
    "BANNER",
    "OBJECTS",
    "DeviceStats",
    "Exploration",
    "Faults",
    "KnownObject",
    "ObjectMotion",
    "VirtualLiberty",
    "VirtualLibertyServer",
    "exploration",
    "get_object",
    "sample",
]
