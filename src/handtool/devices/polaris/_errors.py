"""NDI error and warning codes, and the exceptions they become."""

from __future__ import annotations

from ...exceptions import ProtocolError

__all__ = ["ERROR_CODES", "WARNING_CODES", "PolarisWarning", "error_from_reply"]

#: ``ERRORxx`` codes (hex, as on the wire) and what they mean.
ERROR_CODES: dict[str, str] = {
    "01": "invalid command",
    "02": "command too long",
    "03": "command too short",
    "04": "invalid CRC calculated for the command",
    "05": "time-out on command execution",
    "06": "unable to set up the new communication parameters (COMM failed)",
    "07": "incorrect number of command parameters",
    "08": "invalid port handle selected",
    "09": "invalid mode or tracking priority selected (must be S, D or B)",
    "0C": "command not valid in the current mode",
    "0D": "no tool assigned to the selected port handle",
    "0E": "selected port handle not initialised",
    "0F": "selected port handle not enabled",
    "10": "system not initialised",
    "11": "unable to stop tracking (TSTOP failed)",
    "12": "unable to start tracking (TSTART failed)",
    "13": "unable to initialise the tool in port (PINIT failed)",
    "1E": "unable to read SROM data",
    "1F": "unable to write SROM data",
    "23": "command parameter out of range",
    "28": "too many tools enabled",
    "2B": "requested handle has not been allocated",
    "2C": "requested handle has become unoccupied",
    "2D": "all handles have been allocated",
    "30": "requested port already assigned to a port handle",
    "39": "permission denied",
    "3B": "file not found",
    "F1": "too much environmental infrared",
}

#: ``WARNINGxx`` codes. From NDI's API guides; not verified on a device.
WARNING_CODES: dict[str, str] = {
    "01": "possible hardware fault",
    "02": "the tool violates unique geometry constraints",
}

#: What to do about the errors a user can act on.
_ADVICE = {
    "04": "the line is corrupting commands: check the cable and the baud rate.",
    "0C": "the device is in the wrong mode for it (e.g. TX/BX before TSTART, PINIT while tracking).",
    "10": "send INIT: first (open() does).",
    "2D": "too many tools: free handles (PHF) or load fewer .rom files.",
    "F1": "shield the camera from sunlight or other infrared sources.",
}


class PolarisWarning(UserWarning):
    """A ``WARNINGxx`` reply: the command worked, with a caveat.

    Parameters
    ----------
    message : str
    code : str
        The two hex digits after ``WARNING``.
    """

    def __init__(self, message: str, code: str = "") -> None:
        super().__init__(message)
        self.code = code


def error_from_reply(payload: bytes, command: str = "") -> ProtocolError | None:
    """The exception an ``ERRORxx`` reply stands for, or ``None``.

    Parameters
    ----------
    payload : bytes
        The reply without its CRC, e.g. ``b"ERROR0C"``.
    command : str, default=""
        The command it answered, for the message.

    Returns
    -------
    ProtocolError or None
        With ``.code`` set to the two hex digits and ``.raw`` to the payload.

    Examples
    --------
    >>> err = error_from_reply(b"ERROR0C", "TX:0801")
    >>> err.code, str(err)
    ('0C', "NDI error 0C on 'TX:0801': command not valid in the current mode; ...")
    >>> error_from_reply(b"OKAY") is None
    True
    """
    if not payload.startswith(b"ERROR"):
        return None
    code = payload[5:7].decode("ascii", "replace").upper()
    meaning = ERROR_CODES.get(code, "an error code handtool's table does not list")
    where = f" on {command!r}" if command else ""
    advice = _ADVICE.get(code, "see the NDI API guide for this code.")
    return ProtocolError(
        f"NDI error {code}{where}: {meaning}; {advice}", raw=payload, code=code
    )


def warning_from_reply(payload: bytes, command: str = "") -> PolarisWarning | None:
    """The warning a ``WARNINGxx`` reply stands for, or ``None``.

    Examples
    --------
    >>> warning_from_reply(b"WARNING02", "PENA:0AD").code
    '02'
    """
    if not payload.startswith(b"WARNING"):
        return None
    code = payload[7:9].decode("ascii", "replace").upper()
    meaning = WARNING_CODES.get(code, "a warning code handtool's table does not list")
    where = f" on {command!r}" if command else ""
    return PolarisWarning(f"NDI warning {code}{where}: {meaning}.", code)
