"""``handtool teleop --live``: the glove, the command and the safety state in Foxglove.

Topics, besides the hand views of ``record --live`` (``/glove/tf``,
``/glove/bones``, ``/glove/imus``, ``/imu``, ``/hx711``, ``/jaw`` with
``--jaw``, the tool poses with ``--tracker``):

- ``/teleop/command``: every command sent, roll/pitch/yaw/jaw (deg), and the
  safety state: ``engaged``, ``held``, ``clamped``, ``rate_limited``, its
  ``flags``;
- ``/teleop/measured``: with ``--tracker``, the instrument's measured
  roll/pitch/yaw relative to the wrist marker (the training targets'
  convention) and, with ``--jaw``, the jaw angle from the gauge, at each
  camera frame, to set against the command.
"""

from __future__ import annotations

import threading
from typing import Any

import numpy as np

__all__ = ["TeleopLive"]

_COMMAND_SCHEMA = {
    "type": "object",
    "title": "handtool.teleop_command",
    "properties": {
        k: {"type": t}
        for k, t in (
            ("seq", "integer"),
            ("roll", "number"),
            ("pitch", "number"),
            ("yaw", "number"),
            ("jaw", "number"),
            ("engaged", "boolean"),
            ("held", "boolean"),
            ("clamped", "boolean"),
            ("rate_limited", "boolean"),
            ("latency_us", "number"),
        )
    },
}
_MEASURED_SCHEMA = {
    "type": "object",
    "title": "handtool.teleop_measured",
    "properties": {
        k: {"type": ["number", "null"]} for k in ("roll", "pitch", "yaw", "jaw")
    },
}


class TeleopLive:
    """Everything ``teleop --live`` publishes, around a running Teleoperator.

    Parameters
    ----------
    live : LiveView
        A started live view.
    hand_model : HandModel
    static_pose : StaticPose, optional
        Straightens the skeleton (as in recordings).
    jaw : JawCalibration, optional
        For ``/jaw`` and the measured jaw.
    tracker : Device, optional
        An open Polaris: its frames give the tool poses and the measured
        orientation; read on a thread of its own.
    wrist_tool, tool : str
        The tracker's tool names of the wrist marker and the instrument.
    """

    def __init__(
        self,
        live: Any,
        *,
        hand_model: Any,
        static_pose: Any = None,
        jaw: Any = None,
        tracker: Any = None,
        wrist_tool: str = "wrist",
        tool: str = "tool",
    ) -> None:
        from ..recording import LivePublisher

        self.live = live
        self.publisher = LivePublisher(
            live,
            hand_model=hand_model,
            static_pose=static_pose,
            jaw=jaw,
            wrist_tool=wrist_tool,
        )
        self.jaw = jaw
        self.tracker = tracker
        self.wrist_tool, self.tool = wrist_tool, tool
        self._counts: int | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        if tracker is not None:
            self._thread = threading.Thread(
                target=self._tracker_loop, name="handtool-teleop-tracker", daemon=True
            )
            self._thread.start()

    def _json(self, topic: str, schema: dict[str, Any], t_ns: int, msg: Any) -> None:
        self.publisher.publish_json(topic, schema, t_ns, msg)

    # -------------------------------------------------------- glove frames
    def features(self, base: Any) -> Any:
        """Wrap the Teleoperator's ``features``: each frame is also shown."""

        def features(frame: Any) -> Any:
            try:
                self.publisher.frame("imu-board", frame)
                counts = getattr(frame, "hx711_counts", None)
                if counts is not None:
                    self._counts = int(counts)
            except Exception:  # the view must never stop teleoperation
                self.live.errors += 1
            return base(frame)

        return features

    # ------------------------------------------------------------ commands
    def sink(self, inner: Any) -> Any:
        """A CommandSink that sends to ``inner`` and publishes each command."""
        from ..teleop import CommandSink

        owner = self

        class _LiveSink(CommandSink):
            def send(self, command: Any) -> None:
                inner.send(command)
                owner.command(command)

            def close(self) -> None:
                inner.close()

            def __getattr__(self, name: str) -> Any:  # refused, path...
                return getattr(inner, name)

        return _LiveSink()

    def command(self, cmd: Any) -> None:
        """Publish one command and its safety state on ``/teleop/command``."""
        msg = {
            "timestamp": _stamp(cmd.sent_ns),
            "seq": cmd.seq,
            "roll": cmd.roll,
            "pitch": cmd.pitch,
            "yaw": cmd.yaw,
            "jaw": cmd.jaw,
            "engaged": bool(cmd.engaged),
            "held": bool(cmd.held),
            "clamped": "clamped" in cmd.flags,
            "rate_limited": "rate_limited" in cmd.flags,
            "flags": list(cmd.flags),
            "latency_us": (cmd.sent_ns - cmd.frame_host_ns) / 1e3,
        }
        try:
            self._json("/teleop/command", _COMMAND_SCHEMA, cmd.sent_ns, msg)
        except Exception:  # the view must never stop teleoperation
            self.live.errors += 1

    # ------------------------------------------------------------- tracker
    def measured(self, host_ns: int, fields: dict[str, Any]) -> dict[str, Any] | None:
        """The instrument's measured roll/pitch/yaw (and jaw) from one Polaris frame."""
        from scipy.spatial.transform import Rotation

        from ..datasets import TOOL_EULER_SEQ

        w = np.asarray(fields.get(f"{self.wrist_tool}/quaternion"), dtype=np.float64)
        t = np.asarray(fields.get(f"{self.tool}/quaternion"), dtype=np.float64)
        if w.shape != (4,) or t.shape != (4,):
            return None
        msg: dict[str, Any] = {"timestamp": _stamp(host_ns)}
        if np.isfinite(w).all() and np.isfinite(t).all():
            rel = Rotation.from_quat(w, scalar_first=True).inv() * Rotation.from_quat(
                t, scalar_first=True
            )
            r, p, y = rel.as_euler(TOOL_EULER_SEQ, degrees=True)
            msg.update(roll=float(r), pitch=float(p), yaw=float(y))
        else:
            msg.update(roll=None, pitch=None, yaw=None)  # a marker is hidden
        counts = self._counts
        msg["jaw"] = (
            float(np.asarray(self.jaw.apply([counts]))[0])
            if self.jaw is not None and counts is not None
            else None
        )
        return msg

    def _tracker_loop(self) -> None:
        while not self._stop.is_set():
            try:
                frame = self.tracker.read(timeout=0.1)
            except Exception:  # a lost tracker only stops the measured view
                if self._stop.wait(0.5):
                    return
                continue
            if frame is None:
                continue
            try:
                self.publisher.frame("polaris", frame)
                for stream, (_counter, fields) in frame.stream_records().items():
                    if stream == "polaris":
                        msg = self.measured(frame.host_ns, fields)
                        if msg is not None:
                            self._json(
                                "/teleop/measured", _MEASURED_SCHEMA, frame.host_ns, msg
                            )
            except Exception:
                self.live.errors += 1

    def close(self) -> None:
        """Stop the tracker thread and the publisher."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.publisher.close()


def _stamp(t_ns: int) -> dict[str, int]:
    sec, nsec = divmod(int(t_ns), 1_000_000_000)
    return {"sec": sec, "nsec": nsec}
