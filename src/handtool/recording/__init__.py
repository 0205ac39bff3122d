"""Recording sessions to crash-safe MCAP files, and reading them back.

A :class:`Recorder` runs one reader thread per device and writes every
sample, stamped with the host ``time.monotonic_ns()`` at receipt next to the
device's own counter, to an MCAP file (the ROS 2 bag format, readable by
Foxglove and the ``mcap`` command-line tools). The file is flushed every
half second, so a recording killed with SIGKILL loses at most about that
much; :func:`read_session` reads finished and unfinished files alike and
reports what it recovered::

    from handtool.devices import open as open_device
    from handtool.recording import Recorder, read_session

    board = open_device("imu-board:///dev/ttyACM0")
    polaris = open_device("polaris:///dev/ttyUSB0")
    with Recorder([board, polaris], "s01.mcap", notes="suturing") as rec:
        rec.record(60, on_status=lambda s: print(s, end="\\r"))
    session = read_session("s01.mcap")
    session.streams["imu"]["quaternion"].shape  # (n, 12, 4)

Channels: ``/imu``, ``/hx711``, ``/polaris`` (protobuf, one message per
sample, field names of :mod:`handtool.timeseries`), the Foxglove views
``/glove/tf`` (the hand skeleton), ``/glove/bones``, ``/glove/imus``,
``/polaris/<tool>/pose``, ``/jaw`` (with a jaw calibration), ``/stats``
(each device's rates, drops, corrupt input), and per device
``/<device>/corrupt`` (every rejected line,
with its bytes) and ``/<device>/log`` (errors, reconnections). Metadata:
``handtool.session`` (start time, notes, versions), ``handtool.device.<name>``
(plugin, URL, firmware, configuration), ``handtool.calibration.<name>``,
``handtool.user``, ``handtool.session_end`` (duration, counts, device stats);
attachments ``hand_model.json`` and ``calibration/<name>.json``.

Recordings made by other loggers (the study's CSV logs, ROS 1 bags, XDF
files) come in through :func:`import_recording`, which reads them into the
same streams, counts what it drops (:class:`ImportReport`), and writes them
as session files (:meth:`ImportedSession.write`).
"""

from ._convert import write_session
from ._import import FORMATS, ImportedSession, import_recording
from ._import_mapping import (
    ImportOptions,
    euler_sequence,
    logged_euler_to_quaternion,
)
from ._import_quality import ChannelQuality, ImportReport
from ._live import DEFAULT_LIVE_PORT, LiveView, is_loopback, play_recording
from ._proto import decode_message
from ._reader import Recording, read_session
from ._recorder import Recorder
from ._recover import recover_recording
from ._scan import RecoveryReport
from ._status import RecorderStatus, StreamStatus
from ._views import FoxgloveViews, LivePublisher
from ._writer import SessionWriter

__all__ = [
    "DEFAULT_LIVE_PORT",
    "FORMATS",
    "ChannelQuality",
    "FoxgloveViews",
    "ImportOptions",
    "ImportReport",
    "ImportedSession",
    "LivePublisher",
    "LiveView",
    "Recorder",
    "RecorderStatus",
    "Recording",
    "RecoveryReport",
    "SessionWriter",
    "StreamStatus",
    "decode_message",
    "euler_sequence",
    "import_recording",
    "is_loopback",
    "logged_euler_to_quaternion",
    "play_recording",
    "read_session",
    "recover_recording",
    "write_session",
]
