"""Device plugins: drivers and wire-level emulators.

Open a device by URL; the scheme names the plugin, an optional ``+tcp`` or
``+pyserial`` the transport::

    import handtool.devices
    with handtool.devices.open("imu-board:///dev/ttyACM0?baud=230400") as board:
        for frame in board:
            ...

Plugins register through the entry-point group ``handtool.devices``.
Plugin authors write a driver as a :class:`Device` subclass and its
wire-level emulator as an :class:`Emulator` subclass (fault injection:
:class:`Faults`); see the user guide page "Devices".
"""

from ._base import CorruptRecord, Device, DeviceInfo, DeviceStats, Frame
from ._registry import available, open, register, registry, resolve, unregister
from ._transport import PORT_CHECKLIST, open_transport
from ._url import DeviceURL, parse_device_url

_LAZY = {
    "Emulator",
    "EmulatorServer",
    "Faults",
    "add_transport_arguments",
    "emulator_class",
    "serve_forever",
    "transport_options",
}


def __getattr__(name: str):
    # The emulators need the POSIX transports (pty, termios): import them
    # only when asked, so that drivers import anywhere.
    if name in _LAZY:
        from . import _emulation

        return getattr(_emulation, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "PORT_CHECKLIST",
    "CorruptRecord",
    "Device",
    "DeviceInfo",
    "DeviceStats",
    "DeviceURL",
    "Emulator",
    "EmulatorServer",
    "Faults",
    "Frame",
    "add_transport_arguments",
    "available",
    "emulator_class",
    "open",
    "open_transport",
    "parse_device_url",
    "register",
    "registry",
    "resolve",
    "serve_forever",
    "transport_options",
    "unregister",
]
