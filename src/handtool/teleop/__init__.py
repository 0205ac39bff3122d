"""Live teleoperation: the glove drives the instrument.

:class:`Teleoperator` reads the glove board, runs a fitted model's stepper on
every frame, applies :class:`SafetyLimits` (clamping to the instrument's
range, rate limiting, holding the last command on sensor loss or stale
input) and sends :class:`ToolCommand` objects to a :class:`CommandSink`:
UDP datagrams, a text stream, an MCAP file, or a robot driver of your own.
"""

from ._command import SafetyLimits, ToolCommand
from ._loop import Teleoperator, TeleopStats, quaternion_features
from ._sinks import CommandSink, MCAPSink, StreamSink, UDPSink

__all__ = [
    "CommandSink",
    "MCAPSink",
    "SafetyLimits",
    "StreamSink",
    "TeleopStats",
    "Teleoperator",
    "ToolCommand",
    "UDPSink",
    "quaternion_features",
]
