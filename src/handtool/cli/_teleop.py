"""``handtool teleop``: the glove drives the instrument live."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import sys
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from ._common import (
    add_command,
    at_least,
    load_model,
    make_device,
    model_arguments,
    positive,
    refuse_overwrite,
    status,
)
from ._view import add_live_arguments, start_live

EXAMPLE = """\
handtool teleop dfnn.handtool --board imu-board:///dev/ttyACM0 --pose pose.json \\
    --sink udp --port 9870 --engage key
handtool teleop dfnn.handtool --simulate --sink stdout --duration 5   # no hardware
handtool teleop dfnn.handtool --board imu-board:///dev/ttyACM0 --sink mcap --out commands.mcap
handtool teleop dfnn.handtool --simulate --sink stdout --live   # watch it in Foxglove
handtool teleop dfnn.handtool --board imu-board:///dev/ttyACM0 --tracker polaris:///dev/ttyUSB0 \
    --tools wrist=wrist.rom,tool=tool.rom --jaw jaw.json --live 8765   # command vs measured
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "teleop",
        help="drive the instrument from the glove: model in, tool commands out",
        description=(
            "Read the glove board, run the trained model's real-time stepper on every "
            "frame, and send tool commands (roll, pitch, yaw, jaw in degrees) to a "
            "sink: UDP JSON datagrams (loopback by default), stdout (one JSON line per "
            "command) or an MCAP file. Commands are clamped to the instrument's range "
            "(jaw 0-30 deg) and rate limited; on sensor loss or a stale frame the last "
            "command is held and flagged, never extrapolated. With --engage key, no "
            "motion is sent until the key is pressed (it toggles; q stops). Ctrl-C "
            "stops. Live statistics (input rate, latency p50/p99, held, dropped) go "
            "to stderr and to the session log."
        ),
        example=EXAMPLE,
    )
    model_arguments(p)
    src = p.add_mutually_exclusive_group(required=True)
    src.add_argument(
        "--board", metavar="URL", help="the glove board, e.g. imu-board:///dev/ttyACM0"
    )
    src.add_argument(
        "--simulate",
        action="store_true",
        help="the emulated board playing a simulated surgeon",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=3,
        help="with --simulate: simulation seed (default 3)",
    )
    p.add_argument(
        "--pose",
        help="static-pose calibration (from 'handtool calibrate pose') for this session",
    )
    p.add_argument(
        "--sink",
        choices=("udp", "stdout", "mcap"),
        default="udp",
        help="where commands go (default udp)",
    )
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="udp: destination host (default 127.0.0.1, loopback)",
    )
    p.add_argument(
        "--port", type=int, default=9870, help="udp: destination port (default 9870)"
    )
    p.add_argument(
        "--out",
        help="with --sink mcap: the file to write, e.g. commands.mcap",
    )
    p.add_argument(
        "--engage",
        choices=("none", "key"),
        default="none",
        help="engage signal before motion is sent (default none)",
    )
    p.add_argument(
        "--engage-key",
        default=" ",
        help="with --engage key: the toggle key (default space)",
    )
    p.add_argument(
        "--duration",
        type=float,
        help="stop after this many seconds (default: until Ctrl-C)",
    )
    p.add_argument("--max-frames", type=int, help="stop after this many frames")
    p.add_argument(
        "--low",
        default="-180,-90,-180,0",
        help="lowest roll,pitch,yaw,jaw in deg (default -180,-90,-180,0)",
    )
    p.add_argument(
        "--high",
        default="180,90,180,30",
        help="highest roll,pitch,yaw,jaw in deg (default 180,90,180,30)",
    )
    p.add_argument(
        "--max-rate",
        default="360,360,360,120",
        help="largest change per second, deg/s (default 360,360,360,120)",
    )
    p.add_argument(
        "--start",
        help=(
            "where the instrument is at start, roll,pitch,yaw,jaw in deg: the first "
            "commands ramp from it under the rate limit (default: unknown, the first "
            "command is sent as is, flagged 'first', for the robot to home to)"
        ),
    )
    p.add_argument(
        "--stale-after",
        type=float,
        default=0.1,
        help="hold the last command after this many s without fresh input (default 0.1)",
    )
    p.add_argument(
        "--log",
        help="also write a session log with the statistics to this JSON file",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="replace an existing --log or --out file",
    )
    add_live_arguments(p)
    p.add_argument(
        "--tracker",
        metavar="URL",
        help="with --live: the Polaris, to show the instrument's measured pose "
        "against the command (with --simulate: the emulated one)",
    )
    p.add_argument(
        "--tools", help="with --tracker: wrist=wrist.rom,tool=tool.rom (or 'emulated')"
    )
    p.add_argument(
        "--jaw",
        metavar="FILE",
        help="with --live: a jaw calibration ('handtool calibrate jaw'), to show the "
        "jaw angle the gauge measures",
    )
    p.set_defaults(func=run)


def _four(name: str, text: str) -> tuple[float, float, float, float]:
    try:
        values = tuple(float(v) for v in text.split(","))
    except ValueError:
        values = ()
    if len(values) != 4:
        raise ValueError(
            f"--{name} {text!r}: give four numbers roll,pitch,yaw,jaw in degrees, e.g. 0,0,0,30."
        )
    return values  # type: ignore[return-value]


class KeyEngage:
    """A terminal key toggles the engage signal; ``q`` stops. Starts disengaged."""

    def __init__(self, key: str, on_quit: Any) -> None:
        if not sys.stdin.isatty():
            raise ValueError(
                "--engage key needs a terminal on stdin; use --engage none, or run it in a terminal."
            )
        if len(key) != 1:
            raise ValueError(f"--engage-key {key!r} must be one character.")
        self.key, self.on_quit = key, on_quit
        self.engaged = False
        self._stop = threading.Event()

    def __call__(self) -> bool:
        return self.engaged

    @contextlib.contextmanager
    def listening(self) -> Iterator[None]:
        import termios
        import tty

        fd = sys.stdin.fileno()
        saved = termios.tcgetattr(fd)
        tty.setcbreak(fd)
        thread = threading.Thread(target=self._loop, args=(fd,), daemon=True)
        thread.start()
        try:
            yield
        finally:
            self._stop.set()
            termios.tcsetattr(fd, termios.TCSADRAIN, saved)

    def _loop(self, fd: int) -> None:
        import select

        while not self._stop.is_set():
            ready, _, _ = select.select([fd], [], [], 0.1)
            if not ready:
                continue
            ch = os.read(fd, 1).decode(errors="replace")
            if ch == self.key:
                self.engaged = not self.engaged
                status(
                    "ENGAGED: motion is sent"
                    if self.engaged
                    else "disengaged: no motion is sent"
                )
            elif ch in ("q", "Q"):
                self.on_quit()


def _sink(args: argparse.Namespace) -> Any:
    from ..teleop import MCAPSink, StreamSink, UDPSink

    if args.sink == "udp":
        return UDPSink(host=args.host, port=args.port)
    if args.sink == "stdout":
        return StreamSink(sys.stdout)
    return MCAPSink(args.out, overwrite=args.overwrite)


def _takes_quaternions(model: Any, card: dict[str, Any], name: str) -> bool:
    """Whether the model takes the glove's quaternions (else its joint angles).

    Anything else cannot take glove frames: an error that says what can.
    """
    from ..hand import default_hand_model

    hand = default_hand_model()
    n_in = getattr(model, "n_features_in_", None)
    if n_in == 4 * hand.n_sensors:
        return True
    if n_in == hand.n_joints:
        return False
    what = card.get("representation") or "unknown"
    raise ValueError(
        f"model {name!r} takes {n_in!r} input columns ({what}); teleop feeds it the "
        f"glove's frames, so it needs a model of the {hand.n_joints} joint angles "
        f"(as 'handtool train' writes) or of the {4 * hand.n_sensors} quaternion "
        "columns (a pipeline that starts with JointAngles). Train one with "
        "'handtool train', or step this model yourself in Python "
        "(handtool.streaming.make_stepper)."
    )


def run(args: argparse.Namespace) -> int:
    from ..hand import default_hand_model
    from ..teleop import SafetyLimits, Teleoperator, quaternion_features

    positive("--duration", args.duration, "seconds")
    positive("--stale-after", args.stale_after, "seconds")
    at_least("--max-frames", args.max_frames, 1)
    at_least("--port", args.port, 1)
    if args.sink == "mcap" and not args.out:
        raise ValueError("--sink mcap needs --out FILE, the MCAP file to write.")
    if args.out and args.sink != "mcap":
        raise ValueError(f"--out is for --sink mcap, not --sink {args.sink}.")
    refuse_overwrite("--out", args.out, args.overwrite)
    args.log = args.log or None
    refuse_overwrite("--log", args.log, args.overwrite)
    start = _four("start", args.start) if args.start else None
    low, high = _four("low", args.low), _four("high", args.high)
    if any(lo > hi for lo, hi in zip(low, high, strict=True)):
        raise ValueError(
            f"--low {args.low} exceeds --high {args.high} in some of roll, pitch, "
            "yaw, jaw; give each lower limit at most its upper one."
        )
    limits = SafetyLimits(
        low=low,
        high=high,
        max_rate=_four("max-rate", args.max_rate),
        stale_after_s=args.stale_after,
    )
    model, card = load_model(args)
    quaternion_model = _takes_quaternions(model, card, args.model)
    pose = None
    if args.pose:
        if quaternion_model:
            raise ValueError(
                f"--pose {args.pose!r}: model {args.model!r} takes the glove's "
                "quaternions itself (its pipeline starts with JointAngles, which holds "
                "its own calibration); leave --pose out, or train the model on joint "
                "angles ('handtool train') to apply each session's pose."
            )
        from ..calibration import StaticPose

        pose = StaticPose.load(args.pose)
    if (args.tracker or args.jaw) and args.live is None:
        raise ValueError(
            "--tracker and --jaw are for the live view: add --live [PORT]."
        )
    jaw = None
    if args.jaw:
        from ..calibration import JawCalibration

        jaw = JawCalibration.load(args.jaw)
    op: Any = None
    engage = None
    if args.engage == "key":  # checked before any device is opened
        engage = KeyEngage(args.engage_key, lambda: op.stop())
    with contextlib.ExitStack() as stack:
        if args.simulate:
            from ..datasets import simulate_session
            from ._rig import EmulatedRig

            session = simulate_session(duration_s=60.0, random_state=args.seed)
            with_tracker = args.live is not None
            rig = stack.enter_context(
                EmulatedRig(session, tracker=with_tracker, loop=True)
            )
            board = rig.board
            tracker = rig.polaris if with_tracker else None
            status(
                f"emulated board at {rig.urls['board']}, playing a simulated surgeon"
            )
            if pose is None and not quaternion_model:
                from ..calibration import capture_static_pose

                status("capturing the simulated surgeon's static pose (1.5 s)")
                pose = capture_static_pose(board, 150)
        else:
            board = stack.enter_context(make_device(args.board))
            tracker = None
            if args.tracker:
                tracker = stack.enter_context(
                    make_device(args.tracker, tools=args.tools)
                )
        if pose is None and not quaternion_model:
            status(
                "no --pose: taking every IMU as aligned with its segment; capture the "
                "session's static pose with 'handtool calibrate pose' for real use"
            )
        from ..streaming import make_glove_stepper

        stepper = make_glove_stepper(
            model, static_pose=None if quaternion_model else pose
        )
        sink = stack.enter_context(_sink(args))
        features = quaternion_features
        live = start_live(args.live, args.live_host)
        if live is not None:
            from ._teleop_live import TeleopLive

            stack.callback(live.close)
            view = TeleopLive(
                live,
                hand_model=getattr(board, "hand_model", None) or default_hand_model(),
                static_pose=pose,
                jaw=jaw,
                tracker=tracker,
            )
            stack.callback(view.close)
            sink = view.sink(sink)
            features = view.features(quaternion_features)
        if engage is not None:
            stack.enter_context(engage.listening())
            status(
                f"disengaged: press {'space' if args.engage_key == ' ' else repr(args.engage_key)} to engage, q to stop"
            )
        op = Teleoperator(
            board,
            stepper,
            sink,
            limits=limits,
            start=start,
            engage=engage,
            features=features,
            log_path=args.log,
        )
        previous = None
        if threading.current_thread() is threading.main_thread():
            previous = signal.signal(signal.SIGINT, lambda *_: op.stop())
        tty = sys.stderr.isatty()
        where = {
            "udp": f"udp://{args.host}:{args.port}",
            "stdout": "stdout",
            "mcap": args.out,
        }[args.sink]
        status(
            f"teleoperating: {card.get('estimator', card.get('model_class', 'model'))} -> {where}; Ctrl-C stops"
        )
        while (
            board.read_nowait() is not None
        ):  # start from fresh frames, not stale ones
            pass
        try:
            stats = op.run(
                duration_s=args.duration,
                max_frames=args.max_frames,
                on_status=lambda s: print(
                    s.status_line(),
                    end="\r" if tty else "\n",
                    file=sys.stderr,
                    flush=True,
                ),
            )
        finally:
            if previous is not None:
                signal.signal(signal.SIGINT, previous)
    if tty:
        print(file=sys.stderr)
    status(f"stopped: {stats.status_line()}; flags {stats.flags or 'none'}")
    refused = getattr(sink, "refused", 0)
    if refused:
        status(
            f"{refused} datagrams were refused: nothing listened on {args.host}:{args.port}"
        )
    if args.log:
        status(f"session log: {Path(args.log)}")
    return 0
