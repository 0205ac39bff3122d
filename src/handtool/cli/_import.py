"""``handtool import``: recordings from other loggers -> sessions or a data set."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from ._align import add_grid_options
from ._common import add_command, refuse_overwrite, status

EXAMPLE = """\
handtool import 2017-10-04_14-05.csv -o s01.mcap
handtool import logs/*.csv -o sessions/            # one session per log
handtool import logs/*.csv -o data.npz             # straight to a data set
handtool import run1.bag --map tool=/ndi/Needle/position_cartesian_current -o s.mcap
handtool import walk.xdf --imu-order forearm,hand,... --position-unit mm -o s.mcap
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "import",
        help="import study CSV logs, ROS 1 bags or XDF files as sessions",
        description=(
            "Read recordings made by other loggers: the study's CSV logs (.csv, "
            "its ROS node save_to_file_all.py), ROS 1 bags (.bag, custom message "
            "types decoded from the definitions the bag carries) and XDF files "
            "(.xdf, e.g. LabRecorder's). Writes handtool sessions (.mcap: align, "
            "train, reproduce and the live view work on them unchanged) or, with "
            "-o FILE.npz, an aligned data set. Rows that are no measurement (all "
            "zero before a topic's first message, a value repeated bit for bit "
            "while a device sent nothing, times running backwards) are dropped and "
            "counted, in the report printed here and in each session's metadata."
        ),
        example=EXAMPLE,
    )
    p.add_argument("files", nargs="+", help="the .csv, .bag or .xdf files")
    p.add_argument(
        "-o",
        "--output",
        required=True,
        help="a .mcap session (one file), a folder (one session per file), or a "
        ".npz data set (one group per file)",
    )
    p.add_argument(
        "--overwrite", action="store_true", help="replace existing output files"
    )
    p.add_argument(
        "--format",
        choices=("study-csv", "ros1-bag", "xdf"),
        help="the files' format (default: from each file's suffix)",
    )
    m = p.add_argument_group("mapping (defaults: the study's names and conventions)")
    m.add_argument(
        "--map",
        action="append",
        default=[],
        metavar="ROLE=NAME",
        help="the file's name for imu, joints, tool, wrist, box or another tool: a "
        "CSV column prefix (tool=tool_pose), a bag topic, an XDF stream; "
        "ROLE= leaves it out (repeat for several)",
    )
    m.add_argument(
        "--imu-order",
        help="comma-separated hand model sensor names of the logged IMUs S0, S1, ... "
        "(default: the model's order, the study's glove)",
    )
    m.add_argument(
        "--jaw-channel",
        help="the jaw: a CSV column (default Tool), TOPIC[INDEX] in a bag (default "
        "/hand_joints_array[15]), STREAM[CHANNEL] in an XDF file",
    )
    m.add_argument(
        "--jaw",
        help="jaw calibration JSON: the jaw values are raw gauge counts (default: "
        "degrees)",
    )
    m.add_argument(
        "--euler",
        default="sxyz",
        help="Euler convention of logged orientations: a tf axes name (default sxyz, "
        "tf's euler_from_quaternion default) or a scipy sequence (xyz, ZYX)",
    )
    m.add_argument(
        "--angle-unit",
        choices=("deg", "rad"),
        default="deg",
        help="unit of logged Euler angles (default deg)",
    )
    m.add_argument(
        "--pose-orientation",
        choices=("euler", "quaternion-xyz"),
        default="euler",
        help="what a CSV pose's three orientation columns hold (default euler)",
    )
    m.add_argument(
        "--position-unit",
        choices=("m", "cm", "mm"),
        default="m",
        help="unit of logged positions (default m)",
    )
    m.add_argument(
        "--max-jump",
        type=float,
        default=1.0,
        help="seconds: a larger clock step is a clock event (default 1)",
    )
    add_grid_options(p.add_argument_group("data set output (-o FILE.npz)"), "file")
    p.add_argument("--notes", default="", help="notes kept with each session")
    p.set_defaults(func=run)


def _names(pairs: list[str]) -> dict[str, str]:
    out = {}
    for text in pairs:
        role, sep, name = text.partition("=")
        if not sep or not role.strip():
            raise ValueError(
                f"--map {text!r}: give ROLE=NAME, e.g. --map tool=/ndi/Tool/"
                "position_cartesian_current (or ROLE= to leave a role out)."
            )
        out[role.strip()] = name.strip()
    return out


def _targets(files: list[Path], output: Path) -> list[Path]:
    """The session file each input becomes."""
    if output.suffix == ".mcap":
        if len(files) != 1:
            raise ValueError(
                f"-o {str(output)!r} is one session file for {len(files)} inputs; give "
                "a folder (-o sessions/) for one session per file, or a .npz."
            )
        return [output]
    if output.exists() and not output.is_dir():
        raise ValueError(
            f"-o {str(output)!r} is a file, not a folder, a .mcap or a .npz."
        )
    stems = [f.stem for f in files]
    twice = sorted({s for s in stems if stems.count(s) > 1})
    if twice:
        raise ValueError(
            f"several inputs are named {twice!r}; their sessions would collide in "
            f"{str(output)!r}: import them into different folders."
        )
    return [output / f"{f.stem}.mcap" for f in files]


def run(args: argparse.Namespace) -> int:
    from .._files import commit_staged, discard_staged, staged_path
    from ..calibration import JawCalibration
    from ..recording import ImportOptions, import_recording
    from ._align import _lag

    files = [Path(f) for f in args.files]
    for f in files:
        if not f.is_file():
            raise FileNotFoundError(f"{str(f)!r}: no such file to import.")
    output = Path(args.output)
    to_npz = output.suffix == ".npz"
    targets = [output] if to_npz else _targets(files, output)
    for target in targets:
        refuse_overwrite("-o", target, args.overwrite)
    lag = _lag(args.lag)
    options = ImportOptions(
        names=_names(args.map),
        imu_order=[s.strip() for s in args.imu_order.split(",")]
        if args.imu_order
        else None,
        jaw_channel=args.jaw_channel,
        jaw_calibration=JawCalibration.load(args.jaw) if args.jaw else None,
        euler=args.euler,
        angle_unit=args.angle_unit,
        pose_orientation=args.pose_orientation,
        position_unit=args.position_unit,
        max_jump_s=args.max_jump,
    )
    imports = []
    for f in files:
        imported = import_recording(f, format=args.format, options=options)
        status(str(imported.report))
        imports.append(imported)
    written: list[Path] = []
    try:
        if to_npz:
            written.append(_write_dataset(imports, staged_path(output), args, lag))
        else:
            for imported, target in zip(imports, targets, strict=True):
                target.parent.mkdir(parents=True, exist_ok=True)
                written.append(
                    imported.write(
                        staged_path(target), overwrite=True, notes=args.notes
                    )
                )
        # all or nothing: the outputs appear only once every one is written
        for part, target in zip(written, targets, strict=True):
            commit_staged(part, target)
    except BaseException:
        for part, target in zip(written, targets, strict=False):
            discard_staged(part, target)
        raise
    for target in targets:
        print(target)
    return 0


def _write_dataset(imports: list[Any], path: Path, args: Any, lag: Any) -> Path:
    from ..alignment import build_dataset

    data = build_dataset(
        imports,
        representation=args.representation,
        names=[i.name for i in imports],
        rate=args.rate,
        skip_s=args.skip,
        lag=lag,
    )
    data.meta["imports"] = [i.report.to_dict() for i in imports]
    status(
        f"{len(data):,} rows, {data.X.shape[1]} features, {data.n_sessions} sessions; "
        f"{data.meta.get('n_dropped', 0)} grid rows dropped in the alignment"
    )
    return data.save(path)
