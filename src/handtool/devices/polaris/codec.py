"""The NDI Combined API on the wire, for emulator and tool authors.

Commands and their CRC-16, the reply stream cut into CRC-checked replies,
the BX and TX tracking replies both ways, PHSR, ``ERRORxx``/``WARNINGxx``
codes. Pure functions (bytes in, values out), shared by
:class:`~handtool.devices.polaris.Polaris` and
:class:`~handtool.devices.polaris.PolarisEmulator`; a user of the tracker
needs none of it.

>>> from handtool.devices.polaris.codec import crc16, encode_command
>>> hex(crc16(b"123456789")), encode_command("INIT")
('0xbb3d', b'INIT:E3A5\\r')
"""

from ._codec import (
    BX_START,
    COMM_CODES,
    OPT_OUT_OF_VOLUME,
    OPT_PASSIVE_STRAYS,
    OPT_TRANSFORMS,
    ToolRecord,
    TrackingReply,
    check_options,
    encode_bx,
    encode_command,
    encode_tx,
    freeze_tag,
    parse_bx,
    parse_phsr,
    parse_tx,
)
from ._crc import crc16, crc16_hex
from ._errors import error_from_reply, warning_from_reply
from ._reader import MAX_ASCII_REPLY, MAX_BX_BODY, Reply, ReplyReader
from ._rom import rom_name

__all__ = [
    "BX_START",
    "COMM_CODES",
    "MAX_ASCII_REPLY",
    "MAX_BX_BODY",
    "OPT_OUT_OF_VOLUME",
    "OPT_PASSIVE_STRAYS",
    "OPT_TRANSFORMS",
    "Reply",
    "ReplyReader",
    "ToolRecord",
    "TrackingReply",
    "check_options",
    "crc16",
    "crc16_hex",
    "encode_bx",
    "encode_command",
    "encode_tx",
    "error_from_reply",
    "freeze_tag",
    "parse_bx",
    "parse_phsr",
    "parse_tx",
    "rom_name",
    "warning_from_reply",
]
