"""NDI Polaris / Vega tracker: driver, Combined API codecs and an emulator.

>>> from handtool.devices.polaris import Polaris
>>> dev = Polaris("polaris:///dev/ttyUSB0", tools={"wrist": b"\\x00" * 64})
>>> dev.is_open
False

See :class:`Polaris` for the session it runs, :class:`PolarisEmulator` for
the emulator and ``handtool emulate polaris --pty`` to serve one.
"""

from ._codec import (
    COMM_CODES,
    ToolRecord,
    TrackingReply,
    encode_bx,
    encode_command,
    encode_tx,
    freeze_tag,
    parse_bx,
    parse_phsr,
    parse_tx,
)
from ._crc import crc16, crc16_hex
from ._driver import TX_FIRMWARE, Polaris, PolarisFrame, ToolPose
from ._emulator import PolarisEmulator, default_poses
from ._errors import ERROR_CODES, WARNING_CODES, PolarisWarning, error_from_reply
from ._poses import load_poses
from ._reader import Reply, ReplyReader
from ._rom import EMULATED_TOOLS, emulated_tools, load_rom, rom_name, synthetic_rom

__all__ = [
    "COMM_CODES",
    "EMULATED_TOOLS",
    "ERROR_CODES",
    "TX_FIRMWARE",
    "WARNING_CODES",
    "Polaris",
    "PolarisEmulator",
    "PolarisFrame",
    "PolarisWarning",
    "Reply",
    "ReplyReader",
    "ToolPose",
    "ToolRecord",
    "TrackingReply",
    "crc16",
    "crc16_hex",
    "default_poses",
    "emulated_tools",
    "encode_bx",
    "encode_command",
    "encode_tx",
    "error_from_reply",
    "freeze_tag",
    "load_poses",
    "load_rom",
    "parse_bx",
    "parse_phsr",
    "parse_tx",
    "rom_name",
    "synthetic_rom",
]
