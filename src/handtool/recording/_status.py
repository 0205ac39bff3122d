"""What a recording says about itself: status lines and session metadata."""

from __future__ import annotations

import datetime as _dt
import platform
import socket
import sys
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from .. import __version__
from ..hand import HandModel
from ._codec import to_json_text
from ._schemas import FORMAT_VERSION
from ._writer import SessionWriter

__all__ = [
    "RecorderStatus",
    "StreamStatus",
    "session_end_metadata",
    "session_metadata",
    "write_start_metadata",
]


def session_metadata(
    *,
    notes: str = "",
    hand_model: HandModel | None = None,
    extra: Mapping[str, Any] | None = None,
) -> dict[str, dict[str, Any]]:
    """The metadata records every session file starts with.

    Examples
    --------
    >>> meta = session_metadata(notes="suturing, surgeon A")
    >>> meta["handtool.session"]["notes"], meta["handtool.session"]["format_version"]
    ('suturing, surgeon A', '2')
    """
    now = time.time_ns()
    session: dict[str, Any] = {
        "format_version": FORMAT_VERSION,
        "handtool_version": __version__,
        "started_wall_time": _dt.datetime.fromtimestamp(now / 1e9, _dt.UTC).isoformat(),
        "started_unix_ns": str(now),
        "started_monotonic_ns": str(time.monotonic_ns()),
        "clock": "log_time and publish_time are host time.monotonic_ns() at receipt",
        "hostname": socket.gethostname(),
        "platform": platform.platform(),
        "python": sys.version.split()[0],
        "notes": notes,
    }
    out: dict[str, dict[str, Any]] = {"handtool.session": session}
    if hand_model is not None:
        out["handtool.hand_model"] = {
            "name": hand_model.name,
            "sensors": " ".join(hand_model.sensor_names),
            "joints": " ".join(hand_model.joint_names),
        }
    if extra:
        out["handtool.user"] = {str(k): v for k, v in extra.items()}
    return out


def write_start_metadata(
    writer: SessionWriter,
    *,
    notes: str = "",
    user: Mapping[str, Any] | None = None,
    calibrations: Mapping[str, Any] | None = None,
    devices: Mapping[str, Any] | None = None,
    session: Mapping[str, str] | None = None,
) -> None:
    """Write what every session file starts with, through an open writer.

    The ``handtool.session`` record (with ``session`` added to it),
    ``handtool.hand_model``, ``handtool.user`` (``user``), the hand model
    attachment, each calibration as an attachment and a metadata record,
    and each open device's ``handtool.device.<name>`` (its ``info()``).
    """
    calibrations = dict(calibrations or {})
    devices = dict(devices or {})
    meta = session_metadata(notes=notes, hand_model=writer.hand_model, extra=user)
    meta["handtool.session"].update(session or {})
    meta["handtool.session"]["calibrations"] = " ".join(calibrations)
    if devices:
        meta["handtool.session"]["devices"] = " ".join(devices)
    for name, data in meta.items():
        writer.write_metadata(name, data)
    writer.write_attachment(
        "hand_model.json", to_json_text(writer.hand_model.to_dict())
    )
    for name, cal in calibrations.items():
        text = to_json_text(cal)
        writer.write_attachment(f"calibration/{name}.json", text)
        writer.write_metadata(f"handtool.calibration.{name}", {"json": text})
    for name, dev in devices.items():
        writer.write_metadata(f"handtool.device.{name}", _device_entry(dev))


def _device_entry(dev: Any) -> dict[str, Any]:
    """What an open device says about itself, for its metadata record."""
    try:
        info = dev.info()
        entry = {
            "plugin": info.plugin,
            "url": info.url,
            "firmware": info.firmware,
            "config": info.config,
        }
    except Exception as err:  # a device that cannot say is still recorded
        entry = {
            "plugin": dev.plugin,
            "url": str(dev.url.raw),
            "info_error": repr(err),
        }
    entry["class"] = f"{type(dev).__module__}.{type(dev).__qualname__}"
    return entry


def session_end_metadata(
    status: RecorderStatus, stopped_monotonic_ns: int | None
) -> dict[str, Any]:
    """The ``handtool.session_end`` record of a stopped recording."""
    now = time.time_ns()
    elapsed = status.elapsed_s
    return {
        "stopped_wall_time": _dt.datetime.fromtimestamp(now / 1e9, _dt.UTC).isoformat(),
        "stopped_monotonic_ns": str(stopped_monotonic_ns),
        "duration_s": repr(elapsed),
        "samples": {k: v.count for k, v in status.streams.items()},
        "mean_rate_hz": {
            k: v.count / elapsed if elapsed > 0 else 0.0
            for k, v in status.streams.items()
        },
        "device_stats": status.devices,
        "recorder_dropped": str(status.dropped),
    }


@dataclass
class StreamStatus:
    """Samples recorded so far on one stream and their recent rate."""

    count: int = 0
    rate_hz: float = 0.0


@dataclass
class RecorderStatus:
    """A snapshot of a recording, for a live status line.

    ``str(status)`` is the one-line form the CLI prints.
    """

    elapsed_s: float = 0.0
    running: bool = False
    streams: dict[str, StreamStatus] = field(default_factory=dict)
    devices: dict[str, dict[str, int | float]] = field(default_factory=dict)
    backlog: int = 0
    dropped: int = 0
    messages: int = 0
    bytes_written: int = 0
    error: str | None = None

    @property
    def device_dropped(self) -> int:
        """Frames the devices know they lost (counter gaps), all devices."""
        return sum(int(d.get("dropped", 0)) for d in self.devices.values())

    @property
    def corrupt(self) -> int:
        """Rejected pieces of input, all devices."""
        return sum(int(d.get("corrupt", 0)) for d in self.devices.values())

    @property
    def transient_errors(self) -> int:
        """Errors devices reported and recording rode out, all devices."""
        return sum(int(d.get("transient_errors", 0)) for d in self.devices.values())

    def as_message(self) -> dict[str, Any]:
        """The ``/stats`` message: rates, counts, drops and corrupt input."""
        return {
            "elapsed_s": self.elapsed_s,
            "streams": {
                k: {"count": v.count, "rate_hz": v.rate_hz}
                for k, v in self.streams.items()
            },
            "devices": self.devices,
            "dropped": self.device_dropped + self.dropped,
            "corrupt": self.corrupt,
            "backlog": self.backlog,
            "messages": self.messages,
            "bytes_written": self.bytes_written,
        }

    def __str__(self) -> str:
        h, rem = divmod(int(self.elapsed_s), 3600)
        m, s = divmod(rem, 60)
        parts = [("REC" if self.running else "STOPPED") + f" {h:02d}:{m:02d}:{s:02d}"]
        for name, st in self.streams.items():
            parts.append(f"{name} {st.count:,} @{st.rate_hz:.1f} Hz")
        reconnects = sum(d.get("reconnects", 0) for d in self.devices.values())
        outage = sum(d.get("outage_s", 0.0) for d in self.devices.values())
        errors = self.transient_errors
        parts.append(
            f"drops {self.device_dropped + self.dropped:,}  corrupt {self.corrupt:,}"
            + (f"  errors {errors}" if errors else "")
            + (f"  reconnects {reconnects}" if reconnects else "")
            + (f"  outage {outage:.1f} s" if outage else "")
        )
        parts.append(f"{self.bytes_written / 1e6:.1f} MB")
        if self.backlog > 1000:
            parts.append(f"backlog {self.backlog:,}")
        if self.error:
            parts.append(f"ERROR {self.error}")
        return " | ".join(parts)
