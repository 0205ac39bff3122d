"""Tool definition (.rom) files: loading them, and synthetic ones for tests.

A real NDI tool definition file is a binary image of at most 1024 bytes,
uploaded to a port handle with PVWR in 64-byte chunks; the driver treats it
as opaque bytes. :func:`synthetic_rom` writes small stand-ins in a layout of
handtool's own (not NDI's) that names the tool, so the emulator can tell
which emulated marker body an uploaded file stands for.

Synthetic layout (little-endian): bytes 0-7 ``b"HTROM\\x00\\x01\\x00"``;
8-27 the tool name, ASCII, NUL-padded (20 bytes, the width of an NDI part
number); 28 the marker count ``m``; 32.. ``m`` x 3 float32 marker positions
in mm; zero padding to a multiple of 64 bytes.
"""

from __future__ import annotations

import os
import struct
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

__all__ = [
    "EMULATED_TOOLS",
    "MAX_ROM_BYTES",
    "emulated_tools",
    "load_rom",
    "rom_name",
    "synthetic_rom",
]

#: The tools the emulators track: the simulator's marker bodies.
EMULATED_TOOLS = ("wrist", "tool")

#: PVWR addresses run 0x0000-0x07C0; NDI drivers send at most 1024 bytes.
MAX_ROM_BYTES = 1024
_MAGIC = b"HTROM\x00\x01\x00"


def synthetic_rom(name: str, markers: ArrayLike | None = None) -> bytes:
    """A small tool definition image that names its tool.

    Parameters
    ----------
    name : str
        Tool name, at most 20 ASCII characters, e.g. ``"wrist"``.
    markers : array-like of shape (m, 3), optional
        Marker positions in mm; four markers of a planar rigid body if
        omitted.

    Returns
    -------
    bytes
        A multiple of 64 bytes, at most 1024.

    Examples
    --------
    >>> rom = synthetic_rom("wrist")
    >>> len(rom), rom_name(rom)
    (128, 'wrist')
    """
    raw = name.encode("ascii")
    if not raw or len(raw) > 20:
        raise ValueError(f"tool name must be 1-20 ASCII characters, got {name!r}.")
    if markers is None:
        markers = [[0, 0, 0], [0, 50, 0], [40, 80, 0], [-30, 100, 0]]
    pts = np.asarray(markers, dtype="<f4")
    if pts.ndim != 2 or pts.shape[1] != 3 or not 3 <= len(pts) <= 20:
        raise ValueError(
            f"markers must have shape (m, 3) with 3 <= m <= 20, got {pts.shape!r}."
        )
    image = (
        _MAGIC + raw.ljust(20, b"\0") + struct.pack("<B3x", len(pts)) + pts.tobytes()
    )
    return image + bytes(-len(image) % 64)


def rom_name(rom: bytes) -> str:
    """The tool name in a synthetic image, ``""`` for any other file.

    Examples
    --------
    >>> rom_name(b"\\x00" * 64)
    ''
    """
    if not rom.startswith(_MAGIC) or len(rom) < 28:
        return ""
    return rom[8:28].split(b"\0", 1)[0].decode("ascii", "replace")


def load_rom(source: str | os.PathLike[str] | bytes, *, tool: str = "") -> bytes:
    """The bytes of a tool definition: a path to a .rom file, or the bytes.

    Raises
    ------
    FileNotFoundError
        If the path does not exist.
    ValueError
        If it is empty or longer than 1024 bytes.
    """
    what = f"ROM for tool {tool!r}" if tool else "ROM"
    if isinstance(source, bytes | bytearray | memoryview):
        data = bytes(source)
        where = "given as bytes"
    else:
        path = Path(source)
        if not path.is_file():
            raise FileNotFoundError(
                f"{what}: no such file {str(path)!r}; pass the path of the tool's .rom file."
            )
        data = path.read_bytes()
        where = f"in {str(path)!r}"
    if not 0 < len(data) <= MAX_ROM_BYTES:
        raise ValueError(
            f"{what} {where} has {len(data)} bytes; a tool definition has 1 to {MAX_ROM_BYTES}."
        )
    return data


def emulated_tools() -> dict[str, bytes]:
    """The tool definitions of the emulated rig: a .rom image per marker body.

    ``tools=emulated`` in a Polaris URL (``--tools emulated`` at the command
    line) stands for these.

    Examples
    --------
    >>> sorted(emulated_tools())
    ['tool', 'wrist']
    >>> rom_name(emulated_tools()["tool"])
    'tool'
    """
    return {name: synthetic_rom(name) for name in EMULATED_TOOLS}
