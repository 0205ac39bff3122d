"""Where tool commands go: UDP datagrams, a text stream, an MCAP file, or your robot."""

from __future__ import annotations

import abc
import json
import socket
import sys
from pathlib import Path
from typing import IO, Any, Self

from .._files import commit_staged, discard_staged, staged_path
from ..exceptions import DeviceError, RecordingError
from ._command import ToolCommand

__all__ = ["CommandSink", "MCAPSink", "StreamSink", "UDPSink"]


class CommandSink(abc.ABC):
    """Receives every command of a teleoperation session.

    Subclass it to drive a robot's own interface: implement :meth:`send`
    (called once per glove frame from the control loop, so keep it quick and
    non-blocking) and, if there is something to release, :meth:`close`.

    Examples
    --------
    >>> class Collect(CommandSink):
    ...     def __init__(self):
    ...         self.commands = []
    ...     def send(self, command):
    ...         self.commands.append(command)
    >>> sink = Collect()
    >>> sink.send(ToolCommand(seq=0, frame_counter=0, frame_host_ns=0, sent_ns=0,
    ...                       roll=0.0, pitch=0.0, yaw=0.0, jaw=0.0))
    >>> len(sink.commands)
    1
    """

    @abc.abstractmethod
    def send(self, command: ToolCommand) -> None:
        """Deliver one command."""

    def close(self) -> None:  # noqa: B027 - optional hook
        """Release what the sink holds. Called once, at the end."""

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _encode(command: ToolCommand) -> bytes:
    return json.dumps(command.as_dict(), separators=(",", ":")).encode()


class UDPSink(CommandSink):
    """One JSON datagram per command.

    Parameters
    ----------
    host : str, default="127.0.0.1"
        Destination. Loopback by default: sending motion commands across a
        network has to be asked for.
    port : int, default=9870
        Destination UDP port.

    Examples
    --------
    >>> import socket
    >>> rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    >>> rx.bind(("127.0.0.1", 0))
    >>> with UDPSink(port=rx.getsockname()[1]) as sink:
    ...     sink.send(ToolCommand(seq=3, frame_counter=9, frame_host_ns=0, sent_ns=0,
    ...                           roll=1.0, pitch=2.0, yaw=3.0, jaw=4.0))
    >>> json.loads(rx.recv(2048))["seq"]
    3
    >>> rx.close()
    """

    def __init__(self, *, host: str = "127.0.0.1", port: int = 9870) -> None:
        self.host, self.port = host, int(port)
        #: Datagrams the destination refused (no listener), counted not hidden.
        self.refused = 0
        try:
            info = socket.getaddrinfo(host, self.port, type=socket.SOCK_DGRAM)[0]
            self._sock = socket.socket(info[0], socket.SOCK_DGRAM)
            self._sock.connect(info[4])
        except OSError as err:
            raise DeviceError(
                f"cannot send UDP commands to {host!r}:{port!r} ({err}); check the host name and port."
            ) from err

    def send(self, command: ToolCommand) -> None:
        """Send one command as a JSON datagram."""
        try:
            self._sock.send(_encode(command))
        except ConnectionRefusedError:
            # Nobody listens on the port (yet); UDP carries on, but it is counted.
            self.refused += 1

    def close(self) -> None:
        """Close the socket."""
        self._sock.close()


class StreamSink(CommandSink):
    """One JSON line per command on a text stream (stdout by default).

    Parameters
    ----------
    stream : file-like, default=sys.stdout

    Examples
    --------
    >>> import io
    >>> buf = io.StringIO()
    >>> StreamSink(buf).send(ToolCommand(seq=0, frame_counter=0, frame_host_ns=0,
    ...                                  sent_ns=0, roll=0.0, pitch=0.0, yaw=0.0, jaw=5.0))
    >>> json.loads(buf.getvalue())["jaw"]
    5.0
    """

    def __init__(self, stream: IO[str] | None = None) -> None:
        self._stream = stream if stream is not None else sys.stdout

    def send(self, command: ToolCommand) -> None:
        """Write one command as a JSON line, flushed."""
        self._stream.write(_encode(command).decode() + "\n")
        self._stream.flush()


_COMMAND_SCHEMA: dict[str, Any] = {
    "title": "handtool.ToolCommand",
    "type": "object",
    "properties": {
        "seq": {"type": "integer"},
        "frame_counter": {"type": "integer"},
        "frame_host_ns": {
            "type": "integer",
            "description": "host monotonic_ns at frame receipt",
        },
        "sent_ns": {"type": "integer", "description": "host monotonic_ns when sent"},
        "roll": {"type": "number", "description": "deg"},
        "pitch": {"type": "number", "description": "deg"},
        "yaw": {"type": "number", "description": "deg"},
        "jaw": {"type": "number", "description": "deg"},
        "engaged": {"type": "boolean"},
        "held": {"type": "boolean"},
        "flags": {"type": "array", "items": {"type": "string"}},
    },
}


class MCAPSink(CommandSink):
    """Commands into an MCAP file, topic ``/teleop/command``, JSON encoded.

    Parameters
    ----------
    path : str or Path
        File to create. It is written under a temporary name beside it and
        takes its name at :meth:`close`; leaving a ``with`` block by an
        exception (or :meth:`discard`) leaves no file.
    overwrite : bool, default=False
        Replace an existing file; without it an existing file is an error.

    Examples
    --------
    >>> import tempfile, pathlib
    >>> from mcap.reader import make_reader
    >>> with tempfile.TemporaryDirectory() as d:
    ...     path = pathlib.Path(d) / "cmd.mcap"
    ...     with MCAPSink(path) as sink:
    ...         sink.send(ToolCommand(seq=0, frame_counter=0, frame_host_ns=5,
    ...                               sent_ns=6, roll=0.0, pitch=0.0, yaw=0.0, jaw=1.0))
    ...     with open(path, "rb") as f:
    ...         [m.log_time for _, _, m in make_reader(f).iter_messages()]
    [6]
    """

    def __init__(self, path: str | Path, *, overwrite: bool = False) -> None:
        from mcap.writer import Writer

        self.path = Path(path)
        if self.path.exists() and not overwrite:
            raise FileExistsError(
                f"{str(self.path)!r} exists; pass overwrite=True to replace it."
            )
        self._staged = staged_path(self.path)
        try:
            # closed in close()
            self._file = open(self._staged, "wb")  # noqa: SIM115
        except OSError as err:
            raise RecordingError(
                f"cannot write teleop commands to {str(self.path)!r} ({err})."
            ) from err
        self._writer = Writer(self._file)
        self._writer.start(profile="", library="handtool")
        schema = self._writer.register_schema(
            name="handtool.ToolCommand",
            encoding="jsonschema",
            data=json.dumps(_COMMAND_SCHEMA).encode(),
        )
        self._channel = self._writer.register_channel(
            topic="/teleop/command", message_encoding="json", schema_id=schema
        )

    def send(self, command: ToolCommand) -> None:
        """Write one command to the file as a JSON message."""
        self._writer.add_message(
            channel_id=self._channel,
            log_time=command.sent_ns,
            publish_time=command.frame_host_ns,
            sequence=command.seq,
            data=_encode(command),
        )

    def close(self) -> None:
        """Finish the file and give it its name."""
        if self._file.closed:
            return
        try:
            self._writer.finish()
            self._file.close()
            commit_staged(self._staged, self.path)
        except BaseException:
            self.discard()
            raise

    def discard(self) -> None:
        """Close and delete what was written: a failed session leaves no file."""
        self._file.close()
        discard_staged(self._staged, self.path)

    def __exit__(self, *exc: object) -> None:
        if exc[0] is None:
            self.close()
        else:
            self.discard()
