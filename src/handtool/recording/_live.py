"""A live view: the recording's channels on a Foxglove WebSocket server.

:class:`LiveView` runs the ``foxglove-sdk`` WebSocket server, so the
Foxglove app (``Open connection`` -> ``Foxglove WebSocket``,
``ws://127.0.0.1:8765``) shows the glove, the tools and the jaw while a
session is recorded, teleoperated or played back. It publishes the very
bytes written to the file (same topics, schemas and encodings), so what is
seen live is what is recorded.
"""

from __future__ import annotations

import contextlib
import ipaddress
import threading
import warnings
from collections.abc import Mapping
from typing import Any, Self

from .._checks import check_number

__all__ = ["DEFAULT_LIVE_PORT", "LiveView", "is_loopback", "play_recording"]

#: The Foxglove WebSocket protocol's usual port.
DEFAULT_LIVE_PORT = 8765


def is_loopback(host: str) -> bool:
    """Whether ``host`` is reachable from this machine only.

    Examples
    --------
    >>> is_loopback("127.0.0.1"), is_loopback("localhost"), is_loopback("0.0.0.0")
    (True, True, False)
    """
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


class LiveView:
    """A Foxglove WebSocket server that publishes raw MCAP-style messages.

    Channels are advertised the first time a topic is published. Publishing
    never raises into the caller's loop: a failure is counted in
    :attr:`errors` and the recording goes on.

    Parameters
    ----------
    host : str, default="127.0.0.1"
        Address to listen on. Anything but a loopback address lets every
        machine that reaches this one watch the session: a warning says so.
    port : int, default=8765
        TCP port; 0 picks a free one (see :attr:`port` after :meth:`start`).
    name : str, default="handtool"
        The server name Foxglove shows.
    playback_time_range : (int, int), optional
        For :func:`play_recording`: the recording's time range, ns.

    Examples
    --------
    >>> with LiveView(port=0) as live:
    ...     live.publish("/hello", b'{"n": 1}', 5, schema_name="hello",
    ...                  schema_encoding="jsonschema", schema_data=b"{}",
    ...                  message_encoding="json")
    ...     live.port > 0, live.topics
    (True, ['/hello'])
    """

    def __init__(
        self,
        *,
        host: str = "127.0.0.1",
        port: int = DEFAULT_LIVE_PORT,
        name: str = "handtool",
        playback_time_range: tuple[int, int] | None = None,
    ) -> None:
        check_number(
            "--live port",
            port,
            high=65535,
            inclusive=True,
            integer=True,
            why="0: any free port",
        )
        self.host, self.name = host, name
        self.requested_port = port
        self.playback_time_range = playback_time_range
        self.errors = 0
        self.published = 0
        self._server: Any = None
        self._context: Any = None
        self._channels: dict[str, Any] = {}
        self._lock = threading.Lock()

    @property
    def port(self) -> int:
        """The port the server listens on (after :meth:`start`)."""
        return self._server.port if self._server is not None else self.requested_port

    @property
    def url(self) -> str:
        """``ws://host:port``, for Foxglove's ``Open connection`` dialog."""
        return f"ws://{self.host}:{self.port}"

    @property
    def topics(self) -> list[str]:
        """The topics advertised so far."""
        return list(self._channels)

    def start(self) -> Self:
        """Start listening.

        Raises
        ------
        OSError
            The port is taken, or the address cannot be bound.
        """
        import foxglove

        if not is_loopback(self.host):
            warnings.warn(
                f"the live view listens on {self.host}:{self.requested_port}, not "
                "loopback: every machine that can reach this one can watch the "
                "session. Bind 127.0.0.1 (the default) unless you mean it.",
                UserWarning,
                stacklevel=2,
            )
        self._context = foxglove.Context()
        options: dict[str, Any] = {}
        if self.playback_time_range is not None:
            options["playback_time_range"] = self.playback_time_range
        try:
            self._server = foxglove.start_server(
                name=self.name,
                host=self.host,
                port=self.requested_port,
                context=self._context,
                **options,
            )
        except Exception as err:  # the SDK raises its own error type
            raise OSError(
                f"cannot start the live view on {self.host}:{self.requested_port} "
                f"({err}); choose another port with --live PORT."
            ) from err
        return self

    def channel(
        self,
        topic: str,
        *,
        schema_name: str,
        schema_encoding: str,
        schema_data: bytes,
        message_encoding: str,
        metadata: Mapping[str, str] | None = None,
    ) -> Any:
        """The server's channel for ``topic``, advertised on first use."""
        ch = self._channels.get(topic)
        if ch is None:
            import foxglove

            with self._lock:
                ch = self._channels.get(topic)
                if ch is None:
                    ch = foxglove.Channel(
                        topic,
                        schema=foxglove.Schema(
                            name=schema_name,
                            encoding=schema_encoding,
                            data=bytes(schema_data),
                        ),
                        message_encoding=message_encoding,
                        context=self._context,
                        metadata={str(k): str(v) for k, v in (metadata or {}).items()},
                    )
                    self._channels[topic] = ch
        return ch

    def publish(self, topic: str, data: bytes, log_time: int, **channel: Any) -> None:
        """Send one message (already encoded) to every subscribed client."""
        if self._server is None:
            return
        try:
            self.channel(topic, **channel).log(bytes(data), log_time=int(log_time))
            self.published += 1
        except Exception:  # a live client must never stop a recording
            self.errors += 1

    def close(self) -> None:
        """Stop the server. Safe to call twice."""
        server, self._server = self._server, None
        if server is not None:
            for ch in self._channels.values():
                with contextlib.suppress(Exception):  # closing anyway
                    ch.close()
            server.stop()

    def __enter__(self) -> Self:
        return self if self._server is not None else self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()


#: Channels of the Foxglove views (``view`` metadata): playback recomputes them.
_VIEWS = {"skeleton", "bones", "imus", "pose", "jaw", "tools"}


def _views_for(path: Any, live: LiveView) -> Any:
    """A synchronous LivePublisher with the recording's hand model and calibrations."""
    from ._foxglove import mounts_from_static_pose
    from ._reader import read_session
    from ._views import LivePublisher, jaw_calibration_of

    rec = read_session(path)
    model = rec.hand_model
    if model is None:
        from ..hand import default_hand_model

        model = default_hand_model()
    cal = {
        name: rec.calibration(name)
        for name in ("jaw", "static_pose")
        if f"calibration/{name}.json" in rec.attachments
    }
    mounts = None
    if "static_pose" in cal:
        mounts = mounts_from_static_pose(cal["static_pose"], model)
    return LivePublisher(
        live,
        threaded=False,
        hand_model=model,
        mounts=mounts,
        jaw=jaw_calibration_of(cal.get("jaw")),
    )


def play_recording(
    path: Any,
    live: LiveView,
    *,
    speed: float = 1.0,
    loop: bool = False,
    stop: threading.Event | None = None,
    on_message: Any = None,
) -> int:
    """Publish a recording on a live view, at its recorded pace.

    Every readable message of the file (an unfinished one too) is sent on
    its own topic with its own schema and its log time, ``speed`` times as
    fast as it was recorded (``0``: as fast as possible). The Foxglove
    views (skeleton, bones, IMU status, tool poses, jaw) are computed anew
    from the device streams, at the live rates, as ``record --live`` shows
    them; the views a file holds (at its lower file rate) are not sent.

    Parameters
    ----------
    path : str or Path
        The ``.mcap`` recording.
    live : LiveView
        A started live view.
    speed : float, default=1.0
    loop : bool, default=False
        Start again at the end, until ``stop`` is set.
    stop : threading.Event, optional
        Set it to stop early.
    on_message : callable, optional
        Called with each topic published (for progress).

    Returns
    -------
    n : int
        Messages published from the file (views not counted).
    """
    import time
    from pathlib import Path

    from ._reader import sample_decoder
    from ._scan import RecoveryReport, scan_records

    check_number("speed", speed, inclusive=True, why="0: as fast as possible")
    path = Path(path)
    stop = stop or threading.Event()
    views = _views_for(path, live)
    n = 0
    while not stop.is_set():
        report = RecoveryReport(path=str(path), file_bytes=path.stat().st_size)
        schemas: dict[int, Any] = {}
        channels: dict[int, tuple[str, dict[str, Any]]] = {}
        decoders: dict[int, Any] = {}
        skip: set[int] = set()
        t0_wall = t0_log = None
        for kind, rec in scan_records(path, report):
            if stop.is_set():
                break
            if kind == "schema":
                schemas.setdefault(rec.id, rec)
            elif kind == "channel" and rec.id not in channels:
                schema = schemas.get(rec.schema_id)
                meta = dict(rec.metadata)
                if meta.get("view") in _VIEWS:
                    skip.add(rec.id)
                decoders[rec.id] = sample_decoder(rec, schema)
                channels[rec.id] = (
                    rec.topic,
                    {
                        "schema_name": schema.name if schema else "",
                        "schema_encoding": schema.encoding if schema else "",
                        "schema_data": schema.data if schema else b"",
                        "message_encoding": rec.message_encoding,
                        "metadata": meta,
                    },
                )
            elif kind == "message" and rec.channel_id in channels:
                if rec.channel_id in skip:
                    continue
                if speed > 0:
                    if t0_wall is None:
                        t0_wall, t0_log = time.monotonic_ns(), rec.log_time
                    due = t0_wall + (rec.log_time - t0_log) / speed
                    wait = (due - time.monotonic_ns()) / 1e9
                    if wait > 0 and stop.wait(wait):
                        break
                topic, info = channels[rec.channel_id]
                live.publish(topic, rec.data, rec.log_time, **info)
                n += 1
                decode = decoders.get(rec.channel_id)
                if decode is not None:
                    try:
                        counter, fields = decode(rec.data)
                        stream = info["metadata"].get("stream", "")
                        device = info["metadata"].get("device") or None
                        views.views.on_sample(
                            (device, stream), stream, rec.log_time, fields, counter
                        )
                    except Exception:  # a damaged message shows no view
                        live.errors += 1
                if on_message is not None:
                    on_message(topic)
        if not loop:
            break
    return n
