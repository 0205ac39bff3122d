"""``handtool record``: record the glove and the tracker to an MCAP session file."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

from ._common import (
    add_command,
    make_device,
    positive,
    progress,
    refuse_overwrite,
    status,
)
from ._view import add_live_arguments, start_live

EXAMPLE = """\
handtool record --board imu-board:///dev/ttyACM0 --tracker polaris:///dev/ttyUSB0 \\
    --tools wrist=wrist.rom,tool=tool.rom --calibration jaw.json --calibration pose.json \\
    --duration 120 --notes "suturing, surgeon A" -o s01.mcap
handtool record --simulate --duration 20 -o sim.mcap     # no hardware: the emulated rig
handtool record --simulate --duration 60 --live -o sim.mcap   # and watch it in Foxglove
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "record",
        help="record the glove board and the tracker to a crash-safe MCAP file",
        description=(
            "Record the glove board (12 IMUs + the jaw's HX711) and the NDI Polaris "
            "to one MCAP session file, every sample stamped with the host's "
            "monotonic clock at receipt next to the device's own counter. The file "
            "is flushed every half second, so a crash loses at most that much; "
            "Foxglove opens it (hand skeleton, tool poses). A status line shows "
            "frames, rates and drops; Ctrl-C stops early and keeps the file."
        ),
        example=EXAMPLE,
    )
    p.add_argument(
        "--board", metavar="URL", help="glove board URL, e.g. imu-board:///dev/ttyACM0"
    )
    p.add_argument(
        "--tracker", metavar="URL", help="tracker URL, e.g. polaris:///dev/ttyUSB0"
    )
    p.add_argument(
        "--tools", help="tracker tools: wrist=wrist.rom,tool=tool.rom (or 'emulated')"
    )
    p.add_argument(
        "--simulate",
        action="store_true",
        help="record the emulated rig playing a simulated session (its jaw "
        "calibration and static pose are captured through the emulated board first)",
    )
    p.add_argument(
        "--seed",
        type=int,
        default=0,
        help="with --simulate: simulation seed (default 0)",
    )
    p.add_argument(
        "--transport",
        default="pyserial",
        choices=("pyserial", "pty", "tcp"),
        help="with --simulate: the emulators' byte stream",
    )
    p.add_argument(
        "--duration", type=float, default=60.0, help="seconds to record (default 60)"
    )
    p.add_argument("-o", "--output", required=True, help="the .mcap file to write")
    p.add_argument("--overwrite", action="store_true", help="replace an existing file")
    p.add_argument("--notes", default="", help="operator's notes, kept in the file")
    p.add_argument(
        "--calibration",
        action="append",
        default=[],
        metavar="FILE",
        help="a jaw or static-pose calibration JSON to store in the file (repeatable)",
    )
    p.add_argument(
        "--meta",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="extra metadata (repeatable)",
    )
    add_live_arguments(p)
    p.set_defaults(func=run)


def load_calibrations(paths: list[str]) -> dict[str, Any]:
    """Calibration files by kind: ``{"jaw": JawCalibration, "static_pose": StaticPose}``."""
    from ..calibration import JawCalibration, StaticPose

    out: dict[str, Any] = {}
    for path in paths:
        p = Path(path)
        try:
            kind = json.loads(p.read_text(encoding="utf-8")).get("kind", "")
        except (OSError, json.JSONDecodeError, AttributeError) as err:
            raise ValueError(
                f"--calibration {path!r}: cannot read it as a calibration JSON file ({err})."
            ) from None
        if kind == "handtool.jaw_calibration":
            out["jaw"] = JawCalibration.load(p)
        elif kind == "handtool.static_pose":
            out["static_pose"] = StaticPose.load(p)
        else:
            raise ValueError(
                f"--calibration {path!r} has kind {kind!r}; give files written by "
                "'handtool calibrate jaw' or 'handtool calibrate pose'."
            )
    return out


def _meta(items: list[str]) -> dict[str, str]:
    out = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise ValueError(
                f"--meta {item!r}: write KEY=VALUE, e.g. --meta surgeon=A."
            )
        out[key] = value
    return out


def record_session(recorder: Any, duration_s: float, *, desc: str = "recording") -> Any:
    """Run a Recorder for ``duration_s`` with a progress bar; returns its final status."""
    bar = progress(
        total=round(duration_s),
        desc=desc,
        unit="s",
        bar_format="{l_bar}{bar}| {n:.0f}/{total:.0f} s {postfix}",
    )
    try:
        recorder.start()
        end = time.monotonic() + duration_s
        try:
            while recorder.is_recording and time.monotonic() < end:
                time.sleep(max(0.0, min(1.0, end - time.monotonic())))
                st = recorder.status()
                bar.n = min(round(st.elapsed_s), bar.total)
                rates = " ".join(
                    f"{k} {v.rate_hz:.0f}Hz" for k, v in st.streams.items()
                )
                bar.set_postfix_str(
                    f"{rates} drops {st.device_dropped + st.dropped} corrupt {st.corrupt}"
                )
        except KeyboardInterrupt:
            status("stopping (Ctrl-C)")
        return recorder.stop()
    finally:
        bar.close()


def run(args: argparse.Namespace) -> int:
    from ..recording import Recorder

    positive("--duration", args.duration, "seconds")
    refuse_overwrite("-o", args.output, args.overwrite)
    calibrations = load_calibrations(args.calibration)
    metadata = _meta(args.meta)
    if args.simulate:
        from ..calibration import capture_static_pose
        from ..datasets import simulate_session
        from ._rig import EmulatedRig, emulated_jaw_calibration, instrument_gauge

        gauge = instrument_gauge(args.seed)
        session = simulate_session(
            duration_s=args.duration + 6.0,
            static_pose_s=2.5,
            jaw_gauge=gauge,
            random_state=args.seed,
        )
        metadata.setdefault("simulated", "handtool.datasets.simulate_session")
        metadata.setdefault("seed", str(args.seed))
        if "jaw" not in calibrations:
            status("calibrating the simulated jaw gauge through the emulated board")
            calibrations["jaw"] = emulated_jaw_calibration(gauge, n_samples=20)
        rig = EmulatedRig(session, transport=args.transport)
        board, tracker = rig.open()
        status(
            f"emulated rig: board {rig.urls['board']}, tracker {rig.urls['tracker']}"
        )
        if "static_pose" not in calibrations:
            status("capturing the simulated surgeon's static pose (1.5 s)")
            calibrations["static_pose"] = capture_static_pose(board, 150)
    else:
        if not args.board and not args.tracker:
            raise ValueError(
                "give --board URL and/or --tracker URL (or --simulate to record the emulated rig)."
            )
        rig = None
        board = make_device(args.board) if args.board else None
        tracker = make_device(args.tracker, tools=args.tools) if args.tracker else None
    devices = {
        k: v for k, v in (("imu-board", board), ("polaris", tracker)) if v is not None
    }
    live = None
    try:
        live = start_live(args.live, args.live_host)
        recorder = Recorder(
            devices,
            args.output,
            notes=args.notes,
            metadata=metadata,
            calibrations=calibrations,
            overwrite=args.overwrite,
            live=live,
        )
        final = record_session(recorder, args.duration)
    finally:
        if live is not None:
            live.close()
        if rig is not None:
            rig.close()
    status(str(final))
    print(Path(args.output))
    return 0
