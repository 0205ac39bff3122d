"""The glove board's lines on the wire, for firmware and emulator authors.

Both dialects' encoders and the decoder of one line (see the user guide
page "Glove board protocol"); a user of the board needs none of it.

>>> from handtool.devices.imu_board.codec import decode_line, encode_v1_frame
>>> line = encode_v1_frame(seq=1, time_us=10, q=[16384, 0, 0, 0], cal=[255], hx=None)
>>> decode_line(line, n_sensors=1).seq
1
"""

from ._codec import (
    HX711_MAX,
    HX711_MIN,
    LEGACY_MISSING,
    LEGACY_SCALE,
    MAX_LINE_BYTES,
    PROTOCOL_VERSION,
    Q14_SCALE,
    DecodedLine,
    decode_line,
    encode_legacy_calibration,
    encode_legacy_frame,
    encode_v1_frame,
    encode_v1_info,
    line_crc,
)
from ._driver import INFO_REQUEST
from ._parser import DIALECTS

__all__ = [
    "DIALECTS",
    "HX711_MAX",
    "HX711_MIN",
    "INFO_REQUEST",
    "LEGACY_MISSING",
    "LEGACY_SCALE",
    "MAX_LINE_BYTES",
    "PROTOCOL_VERSION",
    "Q14_SCALE",
    "DecodedLine",
    "decode_line",
    "encode_legacy_calibration",
    "encode_legacy_frame",
    "encode_v1_frame",
    "encode_v1_info",
    "line_crc",
]
