"""``handtool align``: recorded sessions -> one data set file."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ._common import add_command, status

EXAMPLE = """\
handtool align s01.mcap s02.mcap s03.mcap -o data.npz
handtool align s*.mcap --jaw jaw.json --representation quaternions --csv data.csv -o data.npz
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "align",
        help="align recorded sessions into a data set (X, y, groups)",
        description=(
            "Read MCAP session files, put every stream on the host clock (robust "
            "clock models per device), estimate the glove-tracker lag from the data, "
            "resample to one grid (Slerp for orientations, never across a gap) and "
            "build the training arrays: X the 15 joint angles (with each session's "
            "static pose) or the 48 raw quaternion columns (each session's static pose "
            "kept with them for training), y the tool's roll, pitch, "
            "yaw relative to the wrist marker and the jaw from the calibrated gauge, "
            "one group per session. Invalid rows are dropped and counted. Writes a "
            ".npz data set for 'handtool train', 'sweep', 'evaluate' and 'reproduce'."
        ),
        example=EXAMPLE,
    )
    p.add_argument(
        "sessions", nargs="+", help="MCAP session files from 'handtool record'"
    )
    p.add_argument("-o", "--output", required=True, help="the .npz data set to write")
    p.add_argument(
        "--jaw",
        help="jaw calibration JSON for every session (default: each recording's own)",
    )
    p.add_argument(
        "--pose",
        help="static-pose JSON for every session (default: each recording's own)",
    )
    add_grid_options(p, "session")
    p.add_argument(
        "--csv", help="also export the rows as CSV (reads back with --data FILE.csv)"
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace existing -o / --csv files"
    )
    p.set_defaults(func=run)


def add_grid_options(p: Any, what: str) -> None:
    """The data set options 'handtool align' and 'handtool import' share."""
    p.add_argument(
        "--representation",
        choices=("angles", "quaternions"),
        default="angles",
        help="X as joint angles (default) or raw quaternions",
    )
    p.add_argument(
        "--rate",
        type=float,
        default=30.0,
        help="grid rate in Hz (default 30, the study's)",
    )
    p.add_argument(
        "--skip",
        type=float,
        default=0.0,
        help=f"drop the first seconds of each {what} (static pose, pick-up)",
    )
    p.add_argument(
        "--lag",
        default="estimate",
        help="glove-tracker lag: 'estimate' (default), seconds, or 'none'",
    )


def _lag(text: str) -> Any:
    if text == "estimate":
        return "estimate"
    if text == "none":
        return None
    try:
        return float(text)
    except ValueError:
        raise ValueError(
            f"--lag {text!r}: give 'estimate', 'none' or a number of seconds."
        ) from None


def run(args: argparse.Namespace) -> int:
    from ..alignment import build_dataset
    from ..calibration import JawCalibration, StaticPose
    from ..exceptions import CalibrationError
    from ._common import positive, progress, refuse_overwrite

    npz = args.output if args.output.endswith(".npz") else args.output + ".npz"
    refuse_overwrite("-o", npz, args.overwrite)  # Dataset.save adds .npz
    refuse_overwrite("--csv", args.csv, args.overwrite)
    positive("--rate", args.rate, "Hz")
    for path in args.sessions:
        if not Path(path).exists():
            raise FileNotFoundError(f"session file {path!r} does not exist.")
    jaw = JawCalibration.load(args.jaw) if args.jaw else None
    pose = StaticPose.load(args.pose) if args.pose else None
    bar = progress(total=len(args.sessions), desc="aligning", unit="session")
    done: list[str] = []

    def on_session(rec: Any, a: Any) -> None:
        name = Path(args.sessions[len(done)]).name
        done.append(name)
        if not rec.report.complete:
            status(f"{name}: {rec.report}")
        status(a.report())
        if pose is None and _stored(rec, "static_pose") is None:
            status(
                f"{name}: no static pose stored or given (--pose); "
                + (
                    "joint angles assume every IMU is aligned with its segment"
                    if args.representation == "angles"
                    else "'handtool train' and 'reproduce' refuse raw quaternions "
                    "without their session's pose"
                )
            )
        bar.update()

    try:
        # each session with its own stored jaw calibration and static pose
        # unless --jaw / --pose give one for all
        data = build_dataset(
            args.sessions,
            representation=args.representation,
            jaw_calibration=jaw,
            static_pose=pose,
            names=[Path(p).stem for p in args.sessions],
            rate=args.rate,
            skip_s=args.skip,
            lag=_lag(args.lag),
            on_session=on_session,
        )
    except CalibrationError as err:
        if err.missing != "jaw":
            raise
        raise CalibrationError(
            f"{args.sessions[len(done)]!r} holds no jaw calibration, so its gauge "
            "counts cannot become jaw angles; give one with --jaw jaw.json (from "
            "'handtool calibrate jaw --board URL -o jaw.json'), or record with "
            "'handtool record --calibration jaw.json'."
        ) from None
    finally:
        bar.close()
    out = data.save(args.output)
    status(
        f"{len(data):,} rows, {data.X.shape[1]} features, {data.n_sessions} sessions; "
        f"{data.meta.get('n_dropped', 0)} invalid rows dropped"
    )
    if args.csv:
        data.to_csv(args.csv)
        status(f"CSV: {args.csv}")
    print(out)
    return 0


def _stored(rec: Any, name: str) -> Any:
    try:
        return rec.calibration(name)
    except KeyError:
        return None
