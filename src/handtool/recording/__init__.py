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

Channels: ``/imu``, ``/hx711``, ``/polaris`` (JSON, one message per sample,
field names of :mod:`handtool.timeseries`), the Foxglove views
``/glove/tf`` (the hand skeleton), ``/polaris/<tool>/pose`` and
``/polaris/tf``, and per device ``/<device>/corrupt`` (every rejected line,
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
from ._reader import Recording, RecoveryReport, read_session
from ._recorder import Recorder
from ._status import RecorderStatus, StreamStatus
from ._writer import SessionWriter

__all__ = [
    "FORMATS",
    "ChannelQuality",
    "ImportOptions",
    "ImportReport",
    "ImportedSession",
    "Recorder",
    "RecorderStatus",
    "Recording",
    "RecoveryReport",
    "SessionWriter",
    "StreamStatus",
    "euler_sequence",
    "import_recording",
    "logged_euler_to_quaternion",
    "read_session",
    "write_session",
]
