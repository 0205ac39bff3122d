"""Record a session: the glove board and the Polaris to one MCAP file, then read it back.

Real devices::

    python examples/record_session.py --board imu-board:///dev/ttyACM0 \
        --tracker polaris:///dev/ttyUSB0 --tools wrist=wrist.rom,tool=tool.rom \
        --seconds 60 -o session.mcap

No hardware (the emulators play a simulated surgeon)::

    python examples/record_session.py --simulate --seconds 5
"""

from __future__ import annotations

import argparse
import contextlib
import tempfile
from pathlib import Path

import handtool.devices
from handtool.alignment import align_session
from handtool.recording import Recorder, read_session


def record(board_url: str, tracker_url: str, tools, seconds: float, path: Path) -> None:
    # Devices are opened by URL; the scheme picks the plugin (entry points).
    with (
        handtool.devices.open(board_url) as board,
        handtool.devices.open(tracker_url, tools=tools) as tracker,
    ):
        print(
            f"recording {board.info().url} and {tracker.info().url} ({tracker.info().firmware})"
        )
        with Recorder(
            {"imu-board": board, "polaris": tracker},
            path,
            notes="examples/record_session.py",
            overwrite=True,
        ) as recorder:
            final = recorder.record(seconds, on_status=lambda s: print(s, flush=True))
    print(final)


def summarise(path: Path) -> None:
    session = read_session(path)  # also reads files a crash left unfinished
    print(session.report)
    for name, stream in session.streams.items():
        rate = (len(stream) - 1) / max(stream.t[-1], 1e-9) if len(stream) > 1 else 0
        print(
            f"  {name:8s} {len(stream):6d} samples  {rate:6.1f} Hz  fields {sorted(stream.fields)}"
        )
    aligned = align_session(session)  # one clock, one 30 Hz grid, gaps kept
    print(aligned.report())


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--board", help="glove board URL")
    parser.add_argument("--tracker", help="tracker URL")
    parser.add_argument("--tools", help="tracker tools: wrist=wrist.rom,tool=tool.rom")
    parser.add_argument(
        "--simulate", action="store_true", help="record the emulators instead"
    )
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument(
        "-o", "--output", help="MCAP file (default: a temporary one with --simulate)"
    )
    args = parser.parse_args(argv)
    from _simulated import emulated_rig, tools_option

    with contextlib.ExitStack() as stack:
        if args.simulate:
            rig = stack.enter_context(
                emulated_rig(args.seconds + 3.0, static_pose_s=0.0)
            )
            board, tracker, tools = rig.board_url, rig.tracker_url, rig.tools
        elif args.board and args.tracker:
            board, tracker, tools = args.board, args.tracker, tools_option(args.tools)
        else:
            parser.error("give --board and --tracker, or --simulate")
        out = (
            args.output
            or Path(stack.enter_context(tempfile.TemporaryDirectory())) / "session.mcap"
        )
        record(board, tracker, tools, args.seconds, Path(out))
        summarise(Path(out))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
