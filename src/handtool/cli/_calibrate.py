"""``handtool calibrate jaw|pose``: the jaw gauge and the glove's static pose."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import numpy as np

from ._common import (
    add_command,
    at_least,
    make_device,
    operator_prompt,
    positive,
    refuse_overwrite,
    status,
)

#: What to do when stdin ends while a prompt waits for Enter.
_KEYS = "or give --hands-free (or --simulate)"

EXAMPLE = """\
handtool calibrate jaw --board imu-board:///dev/ttyACM0 -o jaw.json
handtool calibrate pose --board imu-board:///dev/ttyACM0 -o pose.json
handtool calibrate jaw --board imu-board:///dev/ttyACM0 --hands-free -o jaw.json
handtool calibrate jaw --simulate -o jaw.json     # no hardware: the emulated board
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "calibrate",
        help="calibrate the jaw gauge (jaw) or capture the glove's static pose (pose)",
        description=(
            "jaw: set the needle holder's jaw to known angles (gauge blocks) in turn; "
            "HX711 counts are recorded at each and a monotone curve is fitted. pose: "
            "hold the hand flat, fingers extended and together, wrist neutral; the "
            "IMU orientations are averaged into the static-pose reference that makes "
            "every joint read zero. Both write a small JSON file for 'handtool record "
            "--calibration' and 'handtool teleop --pose'. On a terminal the operator "
            "presses Enter at each step; --hands-free (the default when stdin is not "
            "a terminal) needs no key: each jaw angle is taken once the counts have "
            "held still for --hold seconds at a new level, the pose once the glove "
            "holds still."
        ),
        example=EXAMPLE,
    )
    sub = p.add_subparsers(dest="what", metavar="{jaw,pose}", required=True)
    jaw = sub.add_parser(
        "jaw",
        help="fit counts -> jaw angle at known angles",
        epilog="example:\n  handtool calibrate jaw --board imu-board:///dev/ttyACM0 --angles 0,10,20,30 -o jaw.json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    pose = sub.add_parser(
        "pose",
        help="capture the static pose",
        epilog="example:\n  handtool calibrate pose --board imu-board:///dev/ttyACM0 --frames 200 -o pose.json",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    for q in (jaw, pose):
        src = q.add_mutually_exclusive_group(required=True)
        src.add_argument(
            "--board",
            metavar="URL",
            help="the glove board, e.g. imu-board:///dev/ttyACM0",
        )
        src.add_argument(
            "--simulate",
            action="store_true",
            help="use the emulated board (no hardware)",
        )
        q.add_argument(
            "--seed", type=int, default=0, help="with --simulate: simulation seed"
        )
        q.add_argument("-o", "--output", required=True, help="JSON file to write")
        q.add_argument(
            "--overwrite", action="store_true", help="replace an existing -o file"
        )
        keys = q.add_mutually_exclusive_group()
        keys.add_argument(
            "--hands-free",
            dest="hands_free",
            action="store_true",
            default=None,
            help="no key presses: wait for the operator to hold still (the default "
            "when stdin is not a terminal)",
        )
        keys.add_argument(
            "--keys",
            dest="hands_free",
            action="store_false",
            help="press Enter at each step (the default on a terminal)",
        )
        q.set_defaults(func=run)
    jaw.add_argument(
        "--angles",
        default="0,10,20,30",
        help="jaw angles in degrees, comma-separated (default 0,10,20,30)",
    )
    jaw.add_argument(
        "--samples",
        type=int,
        default=40,
        help="with --keys: HX711 samples per angle (default 40)",
    )
    jaw.add_argument(
        "--hold",
        type=float,
        default=2.0,
        help="hands-free: seconds the jaw must hold still at each angle (default 2)",
    )
    pose.add_argument(
        "--frames",
        type=int,
        default=200,
        help="frames to average (default 200: 2 s at 100 Hz); hands-free, the "
        "glove must hold still for as many",
    )
    pose.add_argument(
        "--max-spread",
        type=float,
        default=5.0,
        help="largest accepted motion during the capture, deg",
    )


def parse_angles(text: str) -> list[float]:
    try:
        angles = [float(a) for a in text.split(",") if a.strip()]
    except ValueError:
        angles = []
    if len(angles) < 2:
        raise ValueError(
            f"--angles {text!r}: give at least two angles in degrees, e.g. --angles 0,10,20,30."
        )
    return angles


def jaw_fit_report(cal: Any) -> str:
    """How well the jaw calibration is known: noise and leave-one-out error, deg.

    The noise is each angle's spread of counts in degrees; the
    leave-one-out error is, at each inner angle, how far the curve fitted
    without it misses it (how far from straight the gauge is between
    neighbouring angles).
    """
    from ..calibration import JawCalibration

    counts = np.asarray(cal.counts, dtype=np.float64)
    angles = np.asarray(cal.angles, dtype=np.float64)
    spread = np.asarray(cal.spread or np.zeros_like(counts), dtype=np.float64)
    noise = np.abs(cal.apply(counts + spread) - cal.apply(counts - spread)) / 2
    loo = []
    for i in range(1, len(angles) - 1):
        keep = np.arange(len(angles)) != i
        part = JawCalibration(
            angles=tuple(angles[keep]),
            counts=tuple(counts[keep]),
            offset=float(cal.offset),
            tare_angle=float(angles[0]),
        )
        loo.append(abs(float(part.apply(counts[i])) - angles[i]))
    text = (
        f"fit: {len(angles)} angles; noise {noise.max():.3f} deg (1 sd, largest), "
        "exact at the angles set"
    )
    if loo:
        text += f"; leave-one-out error at the inner angles up to {max(loo):.2f} deg"
    return text


def _hands_free(args: argparse.Namespace) -> bool:
    if args.hands_free is not None:
        return bool(args.hands_free)
    return not sys.stdin.isatty()


def run(args: argparse.Namespace) -> int:
    at_least("--samples", getattr(args, "samples", None), 1)
    at_least("--frames", getattr(args, "frames", None), 1)
    positive("--hold", getattr(args, "hold", None), "seconds")
    positive("--max-spread", getattr(args, "max_spread", None), "degrees")
    refuse_overwrite("-o", args.output, args.overwrite)  # before the operator works
    if args.what == "jaw":
        cal = _jaw(args)
        path = cal.save(args.output)
        status(
            "jaw: "
            + ", ".join(
                f"{a:g} deg <- {c:.0f} counts"
                for a, c in zip(cal.angles, cal.counts, strict=True)
            )
        )
        status(jaw_fit_report(cal))
    else:
        cal = _pose(args)
        path = cal.save(args.output)
        status(f"static pose of {len(cal.sensor_names)} sensors captured")
    print(Path(path))
    return 0


def _jaw(args: argparse.Namespace) -> Any:
    from ..calibration import calibrate_jaw

    angles = parse_angles(args.angles)
    if args.simulate:
        from ._rig import emulated_jaw_calibration, instrument_gauge

        status("calibrating the simulated needle holder through the emulated board")
        return emulated_jaw_calibration(
            instrument_gauge(args.seed),
            angles=angles,
            n_samples=args.samples,
            say=status,
        )
    hands_free = _hands_free(args)
    if hands_free:
        status(
            f"hands-free: set the jaw to each angle when asked and hold it still for {args.hold:g} s"
        )
    with make_device(args.board) as board:
        return calibrate_jaw(
            board,
            angles,
            n_samples=args.samples,
            prompt=status if hands_free else operator_prompt("calibrate jaw", _KEYS),
            hands_free=hands_free,
            hold_s=args.hold,
        )


def _pose(args: argparse.Namespace) -> Any:
    from ..calibration import capture_static_pose

    if args.simulate:
        from ..datasets import simulate_session
        from ._rig import EmulatedRig

        session = simulate_session(
            duration_s=6.0, static_pose_s=3.0, random_state=args.seed
        )
        frames = min(args.frames, 250)
        status(f"capturing {frames} frames of the simulated surgeon's static pose")
        with EmulatedRig(session, tracker=False) as rig:
            return capture_static_pose(
                rig.board, frames, max_spread_deg=args.max_spread
            )
    hands_free = _hands_free(args)
    if hands_free:
        status(
            "hands-free: lay the hand flat, fingers extended and together, wrist "
            f"neutral, and keep it still ({args.frames} frames)"
        )
    else:
        operator_prompt("calibrate pose", _KEYS)(
            "Hold the hand flat, fingers extended and together, wrist neutral; press Enter and keep still."
        )
    with make_device(args.board) as board:
        return capture_static_pose(
            board,
            args.frames,
            max_spread_deg=args.max_spread,
            hands_free=hands_free,
            still_deg=min(2.0, args.max_spread),
        )
