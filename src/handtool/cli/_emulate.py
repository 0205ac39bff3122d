"""``handtool emulate``: serve a device emulator, or the whole rig, until interrupted."""

from __future__ import annotations

import argparse
import sys
import threading
from pathlib import Path
from typing import IO, Any

from ..devices import add_transport_arguments, transport_options
from ._common import add_command, at_least, positive, refuse_overwrite, status

EXAMPLE = """\
handtool emulate rig                        # prints the board's and the tracker's URLs
handtool record --board imu-board:///dev/pts/N --tracker 'polaris:///dev/pts/M?tools=emulated' \\
    --duration 10 -o s01.mcap
handtool emulate imu-board --pty            # prints /dev/pts/N, then serves
handtool emulate polaris --tcp 8765 --write-roms roms/
handtool devices --probe polaris+tcp://127.0.0.1:8765 --tools wrist=roms/wrist.rom,tool=roms/tool.rom
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "emulate",
        help="serve an emulated glove board, Polaris, or both (the rig) on a pty or TCP port",
        description=(
            "Serve a device emulator on a pseudo-terminal (any serial client opens "
            "it) or a TCP port, playing a simulated surgeon's session (looping). The "
            "first line on stdout is the device path (--pty) or host:port (--tcp); "
            "it serves until interrupted (Ctrl-C or SIGTERM). 'rig' plays one "
            "surgeon on the glove board (a pty) and the Polaris (--pty or --tcp) "
            "at once, on one clock; its first two lines are the board's and the "
            "tracker's device URLs, as 'handtool record --board URL --tracker URL' "
            "takes them. Until the tracker first tracks, whenever a program opens "
            "the rig's board the emulated operator lays the gloved hand flat and "
            "sets the jaw to each of --angles in turn, holding each --hold seconds: "
            "what 'handtool calibrate jaw' and 'calibrate pose' wait for. From the "
            "first recording on, the surgeon performs the session."
        ),
        example=EXAMPLE,
    )
    p.add_argument(
        "device",
        choices=("imu-board", "polaris", "rig"),
        help="which device to emulate ('rig': the glove board and the Polaris)",
    )
    add_transport_arguments(p)
    p.add_argument(
        "--seconds",
        type=float,
        help="length of the simulated session it loops (default 60; rig 300)",
    )
    p.add_argument("--seed", type=int, default=0, help="simulation seed (default 0)")
    p.add_argument(
        "--dialect",
        choices=("v1", "legacy"),
        default="v1",
        help="imu-board: wire dialect (default v1)",
    )
    p.add_argument(
        "--write-roms",
        metavar="DIR",
        help="polaris: write wrist.rom and tool.rom, the tool files the emulator recognises",
    )
    p.add_argument(
        "--overwrite",
        action="store_true",
        help="with --write-roms: replace existing tool files",
    )
    p.add_argument(
        "--poses",
        metavar="FILE",
        help="polaris: an .npz file of a 'polaris' stream to play instead of a simulated session",
    )
    p.add_argument(
        "--firmware",
        default="Polaris Spectra Rev 010",
        help="polaris: the VER reply's freeze tag (default 'Polaris Spectra Rev 010')",
    )
    p.add_argument(
        "--frame-rate",
        type=float,
        default=60.0,
        help="polaris: camera frames per second (default 60)",
    )
    p.add_argument(
        "--keep-state",
        action="store_true",
        help="polaris: keep the Combined API state when a client leaves (a real "
        "Polaris does; by default it powers on afresh)",
    )
    p.add_argument(
        "--angles",
        default="0,10,20,30",
        help="rig: the operator's gauge-block angles, deg (default 0,10,20,30)",
    )
    p.add_argument(
        "--hold",
        type=float,
        default=3.0,
        help="rig: seconds the operator holds each angle (default 3)",
    )
    p.set_defaults(func=run)


class _FirstLine:
    """Writes through to a stream; after the first line, prints a hint on stderr."""

    def __init__(self, stream: IO[str], hint: Any) -> None:
        self.stream, self.hint, self.done = stream, hint, False
        self._line = ""

    def write(self, text: str) -> int:
        n = self.stream.write(text)
        if not self.done:
            self._line += text  # print() writes the text and the newline apart
            if "\n" in self._line:
                self.done = True
                self.stream.flush()
                self.hint(self._line.split("\n", 1)[0])
        return n

    def flush(self) -> None:
        self.stream.flush()


def _device_emulator(args: argparse.Namespace) -> Any:
    from ..datasets import simulate_session

    seconds = 60.0 if args.seconds is None else args.seconds
    if args.device == "imu-board":
        from ..devices.imu_board import BoardEmulator

        session = simulate_session(duration_s=seconds, random_state=args.seed)
        return BoardEmulator(
            imu=session.streams["imu"],
            hx711=session.streams["hx711"],
            dialect=args.dialect,
            loop=True,
        )
    from ..devices.polaris import PolarisEmulator, load_poses

    if args.poses:
        poses = load_poses(args.poses)
    else:
        poses = simulate_session(duration_s=seconds, random_state=args.seed).streams[
            "polaris"
        ]
    return PolarisEmulator(
        poses=poses,
        firmware=args.firmware,
        frame_rate=args.frame_rate,
        reset_on_disconnect=not args.keep_state,
        loop=True,
    )


def _write_roms(folder: Path, overwrite: bool = False) -> None:
    from ..devices.polaris import emulated_tools

    roms = emulated_tools()
    for name in roms:  # all refused before any is written
        refuse_overwrite("--write-roms", folder / f"{name}.rom", overwrite)
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for name, rom in roms.items():
        paths.append(folder / f"{name}.rom")
        paths[-1].write_bytes(rom)
    status(f"wrote {' and '.join(str(p) for p in paths)}")


def run(args: argparse.Namespace) -> int:
    from ..devices import serve_forever

    if args.device == "rig":
        return _run_rig(args)
    emulator = _device_emulator(args)
    if args.write_roms and args.device == "polaris":
        _write_roms(Path(args.write_roms), args.overwrite)
    transport, options = transport_options(args)

    def hint(address: str) -> None:
        plugin = args.device
        url = (
            f"{plugin}+tcp://{address}"
            if transport == "tcp"
            else f"{plugin}://{address}"
        )
        extra = " --tools emulated" if plugin == "polaris" else ""
        what = (
            f"the poses of {args.poses}"
            if args.poses
            else f"a {60.0 if args.seconds is None else args.seconds:g} s simulated session"
        )
        status(
            f"emulating a {plugin} ({what}, looping) at {address}; "
            f"open it as {url}{extra}, e.g. 'handtool devices --probe {url}{extra}'. Ctrl-C stops."
        )

    return serve_forever(
        emulator, transport, file=_FirstLine(sys.stdout, hint), **options
    )


def rig_emulator(
    *, seconds: float = 300.0, seed: int = 0, angles: Any = None, hold_s: float = 3.0
) -> Any:
    """The :class:`EmulatedRig` of ``handtool emulate rig``: one surgeon, one gauge.

    The board on a pty, the session looping, the bench routine on.
    """
    from ..datasets import simulate_session
    from ._calibrate import parse_angles
    from ._rig import EmulatedRig, instrument_gauge, surgeon_pool

    session = simulate_session(
        surgeon=surgeon_pool(1, seed)[0],
        duration_s=seconds,
        static_pose_s=2.5,
        jaw_gauge=instrument_gauge(seed),
        random_state=seed,
    )
    return EmulatedRig(
        session,
        board_transport="pty",
        loop=True,
        bench=True,
        angles=parse_angles(angles or "0,10,20,30"),
        hold_s=hold_s,
        seed=seed,
    )


def _run_rig(args: argparse.Namespace) -> int:
    import signal

    if args.link:
        raise ValueError(
            "--link names one pty; 'emulate rig' serves two. Leave it out and read "
            "the two URLs it prints."
        )
    if args.poses or args.write_roms:
        raise ValueError(
            "--poses and --write-roms are for 'emulate polaris'; the rig plays its "
            "own session and its URL names its tools (?tools=emulated)."
        )
    positive("--hold", args.hold, "seconds")
    seconds = 300.0 if args.seconds is None else args.seconds
    at_least("--seconds", seconds, 10, "the rig needs at least 10 s")
    rig = rig_emulator(
        seconds=seconds, seed=args.seed, angles=args.angles, hold_s=args.hold
    )
    transport, options = transport_options(args)
    options.pop("link", None)
    stop = threading.Event()
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        board_url, tracker_url = rig.serve(transport, **options)
        print(board_url, flush=True)
        print(tracker_url, flush=True)
        status(
            f"emulating the rig: one simulated surgeon ({seconds:g} s session, looping) on "
            f"the glove board {board_url} and the Polaris {tracker_url}; e.g. "
            f"'handtool calibrate jaw --board {board_url} -o jaw.json', then 'handtool "
            f'record --board {board_url} --tracker "{tracker_url}" -o s01.mcap\'. Ctrl-C stops.'
        )
        try:
            while not stop.wait(0.2):
                pass
        except KeyboardInterrupt:
            pass
    finally:
        rig.close()
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)
    return 0
