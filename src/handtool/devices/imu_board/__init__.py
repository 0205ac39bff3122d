"""The glove board: 12 BNO055 IMUs and an HX711 strain-gauge ADC over serial.

Open it by URL (``imu-board:///dev/ttyACM0?baud=230400``); the driver reads
both wire dialects, auto-detected per line:

- **v1**, handtool's versioned protocol (sequence number, board clock, raw
  Q14 quaternions w first, calibration status per sensor, HX711 counts with
  their own counter, CRC-32), specified in the user guide page
  "Glove board protocol";
- **legacy**, the original study's firmware
  (``{"SC":[counts],"S0":[x,y,z,w],...}``, scalar last, scaled by 10000).

Frames are :class:`BoardFrame` objects with w-first unit quaternions; a
sensor the board could not read is flagged in ``valid`` and NaN, never
identity. The line encoders and decoder, for firmware and emulator authors,
are in :mod:`handtool.devices.imu_board.codec`.
"""

from ._codec import HX711_MAX, HX711_MIN, PROTOCOL_VERSION
from ._driver import IMUBoard
from ._frame import NO_DEVICE_TIME, BoardFrame
from ._parser import BoardParser

_LAZY = {
    "BoardEmulator": "_emulator",
    "LEGACY_BANNER": "_emulator",
    "demo_streams": "_emulator",
}


def __getattr__(name: str):
    # The emulator needs the POSIX transports; import it only when asked.
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(f"{__name__}.{_LAZY[name]}"), name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [
    "HX711_MAX",
    "HX711_MIN",
    "LEGACY_BANNER",
    "NO_DEVICE_TIME",
    "PROTOCOL_VERSION",
    "BoardEmulator",
    "BoardFrame",
    "BoardParser",
    "IMUBoard",
    "demo_streams",
]
