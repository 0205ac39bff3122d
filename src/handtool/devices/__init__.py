"""Device plugins: drivers and wire-level emulators.

Open a device by URL; the scheme names the plugin, an optional ``+tcp`` or
``+pyserial`` the transport::

    import handtool.devices
    with handtool.devices.open("imu-board:///dev/ttyACM0?baud=230400") as board:
        for frame in board:
            ...

Plugins register through the entry-point group ``handtool.devices``.
"""

from ._base import CorruptRecord, Device, DeviceInfo, DeviceStats, Frame
from ._registry import available, open, register, registry, resolve, unregister
from ._transport import PORT_CHECKLIST, open_transport
from ._url import DeviceURL, parse_device_url

__all__ = [
    "PORT_CHECKLIST",
    "CorruptRecord",
    "Device",
    "DeviceInfo",
    "DeviceStats",
    "DeviceURL",
    "Frame",
    "available",
    "open",
    "open_transport",
    "parse_device_url",
    "register",
    "registry",
    "resolve",
    "unregister",
]
