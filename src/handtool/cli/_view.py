"""``handtool view`` and the ``--live`` option of ``record`` and ``teleop``."""

from __future__ import annotations

import argparse
import threading
from typing import Any

from ._common import add_command, at_least, status

EXAMPLE = """\
handtool view s01.mcap                     # then in Foxglove: Open connection, ws://127.0.0.1:8765
handtool view s01.mcap --speed 2 --loop --live-port 8766
"""

#: The Foxglove WebSocket protocol's usual port.
LIVE_PORT = 8765


def add_live_arguments(p: argparse.ArgumentParser, *, flag: bool = True) -> None:
    """``--live [PORT]`` (or, with ``flag=False``, ``--live-port``) and ``--live-host``."""
    if flag:
        p.add_argument(
            "--live",
            nargs="?",
            type=int,
            const=LIVE_PORT,
            default=None,
            metavar="PORT",
            help=f"show it live in Foxglove: serve the Foxglove WebSocket protocol on "
            f"PORT (default {LIVE_PORT}; 0 picks a free one, printed on stderr)",
        )
    else:
        p.add_argument(
            "--live-port",
            type=int,
            default=LIVE_PORT,
            metavar="PORT",
            help=f"port of the Foxglove WebSocket server (default {LIVE_PORT}; 0: any free)",
        )
    p.add_argument(
        "--live-host",
        default="127.0.0.1",
        metavar="ADDRESS",
        help="address the live view listens on (default 127.0.0.1, this machine only; "
        "any other address lets others watch, with a warning)",
    )


def start_live(port: int | None, host: str, **options: Any) -> Any:
    """A started LiveView (or None without a port), announced on stderr."""
    if port is None:
        return None
    import warnings

    from ..recording import LiveView, is_loopback

    live = LiveView(host=host, port=port, **options)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        live.start()
    if not is_loopback(host):
        status(
            f"WARNING: the live view listens on {host}, not only on this machine: "
            "anyone who can reach it can watch; use --live-host 127.0.0.1 unless you mean it"
        )
    status(f"live view: {live.url} (Foxglove: Open connection -> Foxglove WebSocket)")
    return live


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "view",
        help="play a recording back to Foxglove through the live-view server",
        description=(
            "Serve a recording's messages on the Foxglove WebSocket protocol, the same "
            "server and channels as 'record --live' and 'teleop --live', at the pace "
            "they were recorded. Open it in Foxglove with Open connection -> Foxglove "
            "WebSocket and the layout docs/foxglove/handtool-layout.json. Ctrl-C stops."
        ),
        example=EXAMPLE,
    )
    p.add_argument("file", help="the .mcap recording")
    add_live_arguments(p, flag=False)
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="playback speed (default 1: as recorded; 0: as fast as possible)",
    )
    p.add_argument("--loop", action="store_true", help="start again at the end")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..recording import play_recording, read_session

    at_least("--speed", args.speed, 0, "0 plays as fast as possible")
    status(str(read_session(args.file).report))
    live = start_live(args.live_port, args.live_host)
    stop = threading.Event()
    try:
        n = play_recording(args.file, live, speed=args.speed, loop=args.loop, stop=stop)
    except KeyboardInterrupt:
        stop.set()
        n = 0
    finally:
        live.close()
    status(f"played {n:,} messages")
    return 0
