"""``handtool calibrate jaw|pose``: the jaw gauge and the glove's static pose."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ._common import (
    add_command,
    at_least,
    make_device,
    operator_prompt,
    refuse_overwrite,
    status,
)

EXAMPLE = """\
handtool calibrate jaw --board imu-board:///dev/ttyACM0 -o jaw.json
handtool calibrate pose --board imu-board:///dev/ttyACM0 -o pose.json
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
            "--calibration' and 'handtool teleop --pose'."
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
        q.set_defaults(func=run)
    jaw.add_argument(
        "--angles",
        default="0,10,20,30",
        help="jaw angles in degrees, comma-separated (default 0,10,20,30)",
    )
    jaw.add_argument(
        "--samples", type=int, default=40, help="HX711 samples per angle (default 40)"
    )
    pose.add_argument(
        "--frames",
        type=int,
        default=200,
        help="frames to average (default 200: 2 s at 100 Hz)",
    )
    pose.add_argument(
        "--max-spread",
        type=float,
        default=5.0,
        help="largest accepted motion during the capture, deg",
    )


def _angles(text: str) -> list[float]:
    try:
        angles = [float(a) for a in text.split(",") if a.strip()]
    except ValueError:
        angles = []
    if len(angles) < 2:
        raise ValueError(
            f"--angles {text!r}: give at least two angles in degrees, e.g. --angles 0,10,20,30."
        )
    return angles


def run(args: argparse.Namespace) -> int:
    at_least("--samples", getattr(args, "samples", None), 1)
    at_least("--frames", getattr(args, "frames", None), 1)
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
    else:
        cal = _pose(args)
        path = cal.save(args.output)
        status(f"static pose of {len(cal.sensor_names)} sensors captured")
    print(Path(path))
    return 0


def _jaw(args: argparse.Namespace) -> Any:
    from ..calibration import calibrate_jaw

    angles = _angles(args.angles)
    if args.simulate:
        from ._rig import emulated_jaw_calibration, instrument_gauge

        status("calibrating the simulated needle holder through the emulated board")
        return emulated_jaw_calibration(
            instrument_gauge(args.seed),
            angles=angles,
            n_samples=args.samples,
            say=status,
        )
    with make_device(args.board) as board:
        return calibrate_jaw(
            board,
            angles,
            n_samples=args.samples,
            prompt=operator_prompt("calibrate jaw"),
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
    operator_prompt("calibrate pose")(
        "Hold the hand flat, fingers extended and together, wrist neutral; press Enter and keep still."
    )
    with make_device(args.board) as board:
        return capture_static_pose(board, args.frames, max_spread_deg=args.max_spread)
