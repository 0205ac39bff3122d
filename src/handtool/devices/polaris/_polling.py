"""Polling a tracking Combined API device: pacing, timeouts, pipelined polls."""

from __future__ import annotations

import logging
import math
import time
import warnings
from collections import deque
from typing import TYPE_CHECKING

from ...exceptions import DeviceError, ProtocolError
from ._codec import Reply, parse_bx, parse_tx
from ._errors import error_from_reply, warning_from_reply
from ._frame import PolarisFrame, ToolPose
from ._session import IDLE_GAP

if TYPE_CHECKING:
    from .._base import DeviceStats
    from ._errors import PolarisWarning
    from ._reader import ReplyReader

__all__ = ["Polling"]

_log = logging.getLogger("handtool.devices")


class Polling:
    """BX/TX polling for :class:`~handtool.devices.polaris.Polaris` (a mixin).

    Polls are paced to the camera's frame rate, up to ``max_in_flight`` at
    a time; a poll whose reply does not come is noticed after half a frame
    period plus the round trip and polled again; replies become frames in
    frame-number order.
    """

    if TYPE_CHECKING:  # what the driver holds and does (see Polaris)
        max_in_flight: int
        max_timeouts: int
        reply_timeout: float
        frame_rate: float
        reply_options: int
        mode: str
        handles: dict[str, int]
        early_polls: int
        late_replies: int
        warnings: list[PolarisWarning]
        stats: DeviceStats
        _is_open: bool
        _lost: DeviceError | None
        _in_flight: deque[float]
        _presumed: deque[float]
        _ready: deque[PolarisFrame]
        _rtts: deque[float]
        _srtt: float | None
        _rttvar: float
        _rtt_floor: float
        _next_poll: float
        _last_frame: int | None
        _timeouts: int
        _poll_text: str
        _poll_command: bytes
        _reader: ReplyReader

        def _read_some(self, wait: float) -> bytes: ...
        def _write(self, data: bytes) -> None: ...
        def _lose(self, err: BaseException) -> DeviceError: ...
        def _still_lost(self) -> DeviceError: ...
        def _record_corrupt(self, raw: bytes, reason: str) -> None: ...

    def _poll_timeout(self, period: float) -> float:
        """Seconds to wait for a poll's reply before polling again, at most
        ``reply_timeout``: half a camera period plus the link's round trip
        and its spread, so that the poll again still gets the frame whose
        reply was lost. (With polls pipelined, the shortest recent round
        trip and 1.5 periods: a lost reply leaves a poll on the books that
        inflates the measured round trips, which must not lengthen the
        timeout that clears it.)"""
        if self.max_in_flight > 1 and self._rtts:
            return min(1.5 * period + self._rtt_floor, self.reply_timeout)
        rtt = 0.0 if self._srtt is None else self._srtt + 4 * self._rttvar
        return min(0.5 * period + rtt, self.reply_timeout)

    def _poll_frame(self, timeout: float | None) -> PolarisFrame | None:
        if self._ready:
            return self._ready.popleft()
        if not self._is_open:  # closed, from another thread
            return None
        if self._lost is not None:
            raise self._still_lost()
        deadline = None if timeout is None else time.monotonic() + timeout
        period = 1.0 / self.frame_rate
        reader = self._reader
        in_flight = self._in_flight
        while True:
            if not self._is_open:  # close() is waiting for this read
                return None
            now = time.monotonic()
            if len(in_flight) < self.max_in_flight and now >= self._next_poll:
                self._write(self._poll_command)
                in_flight.append(now)
                if self.max_in_flight > 1:  # steady, a little faster than the camera
                    self._next_poll = now + 0.8 * period
                continue
            # Wait for bytes until the next thing to do: a poll due, the
            # oldest poll timing out, or the caller's deadline.
            until = self._next_poll if len(in_flight) < self.max_in_flight else math.inf
            if in_flight:
                until = min(until, in_flight[0] + self._poll_timeout(period))
            if deadline is not None:
                until = min(until, deadline)
            wait = max(min(until - now, IDLE_GAP), 0.0)
            corrupt_before = reader.corrupt
            data = self._read_some(wait)
            replies = reader.feed(data)
            if data:  # stamped after parsing: a slow parse is not a silent line
                self._rx_at = time.monotonic()
            elif reader.pending and time.monotonic() - self._rx_at > IDLE_GAP:
                # A stall of this thread looks like a silent line too: take
                # what has arrived meanwhile before cutting the reply short.
                more = self._read_some(0.0)
                if more:
                    replies = reader.feed(more)
                    self._rx_at = time.monotonic()
                else:
                    replies = reader.finish()  # the rest is not coming
            now = time.monotonic()
            if reader.corrupt > corrupt_before and not reader.pending and in_flight:
                in_flight.popleft()  # answered with bad bytes: ask again now
                self._next_poll = min(self._next_poll, now)
            self._take_replies(replies, now, period)
            if self._ready:
                return self._ready.popleft()
            # (A reply still arriving is not late: a poll now would only
            # have its answer interleaved with the rest of this one.)
            receiving = reader.pending and now - self._rx_at < IDLE_GAP
            if (
                in_flight
                and not receiving
                and now - in_flight[0] >= self._poll_timeout(period)
            ):
                more = self._read_some(0.0)  # arrived while this thread stalled?
                if more:
                    self._rx_at = time.monotonic()
                    self._take_replies(reader.feed(more), self._rx_at, period)
                    continue
                # a reply cut short: settle it
                self._take_replies(reader.finish(), now, period)
                self._poll_timed_out(now)
                if self._ready:
                    return self._ready.popleft()
                continue
            if deadline is not None and now >= deadline:
                return None

    def _take_replies(self, replies: list[Reply], now: float, period: float) -> None:
        """Take every reply; an ``ERRORxx`` among them is raised after the
        others are taken (their frames wait in the queue for the next read)."""
        error: ProtocolError | None = None
        for reply in replies:
            try:
                self._take_reply(reply, now, period)
            except ProtocolError as err:
                error = error or err
        if error is not None:
            raise error

    def _take_reply(self, reply: Reply, now: float, period: float) -> None:
        """One reply to a poll: a frame (queued), a repeat, an error or junk."""
        presumed, in_flight = self._presumed, self._in_flight
        while presumed and presumed[0] < now:
            presumed.popleft()  # long enough: that reply was lost
        # Replies come in the order of the polls. With one poll at a time, a
        # reply much sooner after the poll in flight than a round trip
        # answers the poll that had timed out (late, not lost): taking it for
        # the new poll's would leave two in flight from then on. (With more
        # in flight, one lost reply leaves one poll too many on the books
        # until a timeout clears it: harmless.)
        srtt = self._srtt or 0.0
        late = (
            self.max_in_flight == 1
            and presumed
            and in_flight
            and now - in_flight[0] < 0.5 * srtt
        )
        if in_flight and not late:
            rtt = now - in_flight.popleft()
            self._rtts.append(rtt)
            self._rtt_floor = min(self._rtts)
            if self._srtt is None:
                self._srtt, self._rttvar = rtt, rtt / 2
            else:  # as TCP does (RFC 6298)
                self._rttvar += 0.25 * (abs(self._srtt - rtt) - self._rttvar)
                self._srtt += 0.125 * (rtt - self._srtt)
        else:
            if presumed:
                presumed.popleft()
            self.late_replies += 1
        self._reply_at = now
        self._timeouts = 0
        frame = self._frame_from(reply, period)
        if frame is not None:
            self._ready.append(frame)

    def _poll_timed_out(self, now: float) -> None:
        sent = self._in_flight.popleft()
        if self.max_in_flight == 1:  # its reply may yet come, about now
            self._presumed.append(now + self._poll_timeout(1.0 / self.frame_rate))
        self.stats.timeouts += 1  # not corrupt: nothing came
        _log.debug(
            "no reply to %r within %.3f s; polled again", self._poll_text, now - sent
        )
        self._next_poll = min(self._next_poll, now)
        self._timeouts += 1
        if (
            self._timeouts >= self.max_timeouts
            and now - self._reply_at >= self.reply_timeout
        ):
            for reply in self._reader.finish():
                self._record_corrupt(
                    reply.payload, f"late reply to {self._poll_text!r}"
                )
            raise self._lose(
                TimeoutError(
                    f"{self._timeouts} polls in a row without a reply, none for "
                    f"{now - self._reply_at:.1f} s"
                )
            )

    def _frame_from(self, reply: Reply, period: float) -> PolarisFrame | None:
        host_ns = time.monotonic_ns()
        payload = reply.payload
        if not reply.binary:
            err = error_from_reply(payload, self._poll_text)
            if err is not None:
                # The device is there and answered: poll again a frame later
                # (an ERROR repeated at once would only come back faster).
                self._next_poll = time.monotonic() + period
                self.stats.device_errors += 1
                raise err
            warning = warning_from_reply(payload, self._poll_text)
            if warning is not None:
                self._next_poll = time.monotonic() + period
                self.stats.device_errors += 1
                self.warnings.append(warning)
                warnings.warn(warning, stacklevel=4)
                return None
        if reply.binary != (self.mode == "bx"):
            self._record_corrupt(
                payload, f"reply of the wrong kind to {self._poll_text!r}"
            )
            return None
        try:
            parsed = (parse_bx if reply.binary else parse_tx)(
                payload, self.reply_options
            )
        except ProtocolError as err:
            self._record_corrupt(payload, str(err))
            return None
        counter = max((t.frame for t in parsed.tools), default=-1)
        if counter < 0:
            self._record_corrupt(
                payload, "tracking reply without a frame number (no tool enabled)"
            )
            self._next_poll = time.monotonic() + period
            return None
        last = self._last_frame
        if last is not None and counter <= last:
            if counter == last:  # polled before the camera's next frame
                self.early_polls += 1
                if self.max_in_flight == 1:
                    self._next_poll = time.monotonic() + period / 8
            else:  # the device sent an older frame again
                self.stats.duplicates += 1
            return None
        if last is not None and counter > last + 1:
            self.stats.dropped += counter - last - 1
        self._last_frame = counter
        if self.max_in_flight == 1:
            self._next_poll = time.monotonic() + 0.75 * period
        records = {t.handle: t for t in parsed.tools}
        tools = {
            name: ToolPose.from_record(records.get(h), h)
            for name, h in self.handles.items()
        }
        self.stats.received += 1
        return PolarisFrame(host_ns, counter, tools, parsed.system_status)
