"""``handtool emulate``: serve a device emulator until interrupted."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import IO, Any

from ..devices._emulation import add_transport_arguments, transport_options
from ._common import add_command, refuse_overwrite, status

EXAMPLE = """\
handtool emulate imu-board --pty            # prints /dev/pts/N, then serves
handtool record --board imu-board:///dev/pts/N --duration 10
handtool emulate polaris --tcp 8765 --write-roms roms/
handtool devices --probe polaris+tcp://127.0.0.1:8765 --tools wrist=roms/wrist.rom,tool=roms/tool.rom
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "emulate",
        help="serve an emulated glove board or Polaris on a pty or TCP port",
        description=(
            "Serve a device emulator on a pseudo-terminal (any serial client opens "
            "it) or a TCP port, playing a simulated surgeon's session (looping). The "
            "first line on stdout is the device path (--pty) or host:port (--tcp); "
            "it serves until interrupted (Ctrl-C or SIGTERM)."
        ),
        example=EXAMPLE,
    )
    p.add_argument(
        "device", choices=("imu-board", "polaris"), help="which device to emulate"
    )
    add_transport_arguments(p)
    p.add_argument(
        "--seconds",
        type=float,
        default=60.0,
        help="length of the simulated session it loops (default 60)",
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
        help="with --write-roms: replace existing wrist.rom and tool.rom",
    )
    p.set_defaults(func=run)


class _FirstLine:
    """Writes through to a stream; after the first line, prints a hint on stderr."""

    def __init__(self, stream: IO[str], hint: Any) -> None:
        self.stream, self.hint, self.done = stream, hint, False

    def write(self, text: str) -> int:
        n = self.stream.write(text)
        if not self.done and "\n" in text:
            self.done = True
            self.stream.flush()
            self.hint(text.split("\n", 1)[0])
        return n

    def flush(self) -> None:
        self.stream.flush()


def run(args: argparse.Namespace) -> int:
    from ..datasets import simulate_session
    from ..devices._emulation import serve_forever

    session = simulate_session(duration_s=args.seconds, random_state=args.seed)
    if args.device == "imu-board":
        from ..devices.imu_board import BoardEmulator

        emulator: Any = BoardEmulator(
            imu=session.streams["imu"],
            hx711=session.streams["hx711"],
            dialect=args.dialect,
            loop=True,
        )
    else:
        from ..devices.polaris import PolarisEmulator

        emulator = PolarisEmulator.from_session(session, loop=True)
        if args.write_roms:
            from ._rig import synthetic_tools

            folder = Path(args.write_roms)
            roms = synthetic_tools()
            for name in roms:
                refuse_overwrite("--write-roms", folder / f"{name}.rom", args.overwrite)
            folder.mkdir(parents=True, exist_ok=True)
            for name, rom in roms.items():
                (folder / f"{name}.rom").write_bytes(rom)
            status(f"wrote {folder / 'wrist.rom'} and {folder / 'tool.rom'}")
    transport, options = transport_options(args)

    def hint(address: str) -> None:
        plugin = args.device
        url = (
            f"{plugin}+tcp://{address}"
            if transport == "tcp"
            else f"{plugin}://{address}"
        )
        extra = " --tools emulated" if plugin == "polaris" else ""
        status(
            f"emulating a {plugin} ({args.seconds:g} s simulated session, looping) at {address}; "
            f"open it as {url}{extra}, e.g. 'handtool devices --probe {url}{extra}'. Ctrl-C stops."
        )

    return serve_forever(
        emulator, transport, file=_FirstLine(sys.stdout, hint), **options
    )
