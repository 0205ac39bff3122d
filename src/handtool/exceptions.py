"""The exceptions handtool raises.

Every error handtool raises on purpose derives from :class:`HandtoolError`.
Each child also derives from the builtin exception a caller would naturally
catch, so ``except OSError`` around device code or ``except ValueError``
around a calibration keeps working without knowing about handtool.

Examples
--------
>>> from handtool.exceptions import DeviceError, HandtoolError
>>> try:
...     raise DeviceError("port '/dev/ttyX' not found")
... except OSError as err:
...     print(type(err).__name__, isinstance(err, HandtoolError))
DeviceError True
"""

from __future__ import annotations

__all__ = [
    "AlignmentError",
    "CalibrationError",
    "DataWarning",
    "DeviceError",
    "HandModelError",
    "HandtoolError",
    "ProtocolError",
    "RecordingError",
]


class HandtoolError(Exception):
    """Base class of every error handtool raises on purpose."""


class HandModelError(HandtoolError, ValueError):
    """A hand model is inconsistent: unknown sensor, cycle, duplicate joint."""


class DeviceError(HandtoolError, OSError):
    """A device cannot be opened, stopped answering, or was unplugged."""


class ProtocolError(DeviceError):
    """A device sent bytes that do not follow its protocol.

    Parameters
    ----------
    message : str
        What was wrong.
    raw : bytes, default=b""
        The offending bytes, kept so they can be logged and inspected.
    code : str or None, default=None
        The device's own error code, when it sent one (e.g. NDI ``"04"``).

    Examples
    --------
    >>> err = ProtocolError("bad CRC", raw=b"OKAY0000\\r")
    >>> err.raw
    b'OKAY0000\\r'
    """

    def __init__(self, message: str, *, raw: bytes = b"", code: str | None = None):
        super().__init__(message)
        self.raw = bytes(raw)
        self.code = code

    def __reduce__(self):
        return (_rebuild_protocol_error, (str(self), self.raw, self.code))


def _rebuild_protocol_error(message, raw, code):
    return ProtocolError(message, raw=raw, code=code)


class CalibrationError(HandtoolError, ValueError):
    """A calibration cannot be computed or loaded from what was given.

    Parameters
    ----------
    message : str
        What was wrong.
    missing : str or None, default=None
        The calibration that is missing (``"jaw"``, ``"static_pose"``), when
        the error is that none was given or stored: a caller (the command
        line) can then say how to give one in its own terms.

    Examples
    --------
    >>> CalibrationError("no jaw calibration", missing="jaw").missing
    'jaw'
    """

    def __init__(self, message: str, *, missing: str | None = None):
        super().__init__(message)
        self.missing = missing

    def __reduce__(self):
        return (_rebuild_calibration_error, (str(self), self.missing))


def _rebuild_calibration_error(message, missing):
    return CalibrationError(message, missing=missing)


class AlignmentError(HandtoolError, ValueError):
    """Streams cannot be put on one clock or one grid."""


class RecordingError(HandtoolError, OSError):
    """A recording cannot be written or read back."""


class DataWarning(UserWarning):
    """Data that cannot be right: a constant target, an unsure lag, a degenerate fit.

    Nothing is refused (the data may still be what the user wants), but the
    numbers computed from them would mislead without a word.
    """
