"""NDI Polaris / Vega tracker: the driver and its wire-level emulator.

>>> from handtool.devices.polaris import Polaris
>>> dev = Polaris("polaris:///dev/ttyUSB0", tools={"wrist": b"\\x00" * 64})
>>> dev.is_open
False

See :class:`Polaris` for the session it runs, :class:`PolarisEmulator` for
the emulator and ``handtool emulate polaris --pty`` to serve one. The
Combined API codecs (commands, CRC, BX/TX replies), for emulator and tool
authors, are in :mod:`handtool.devices.polaris.codec`.
"""

from ._driver import TX_FIRMWARE, Polaris, PolarisFrame, ToolPose
from ._emulator import PolarisEmulator, default_poses
from ._errors import ERROR_CODES, WARNING_CODES, PolarisWarning
from ._poses import load_poses
from ._rom import EMULATED_TOOLS, emulated_tools, load_rom, synthetic_rom

__all__ = [
    "EMULATED_TOOLS",
    "ERROR_CODES",
    "TX_FIRMWARE",
    "WARNING_CODES",
    "Polaris",
    "PolarisEmulator",
    "PolarisFrame",
    "PolarisWarning",
    "ToolPose",
    "default_poses",
    "emulated_tools",
    "load_poses",
    "load_rom",
    "synthetic_rom",
]
