"""Run the Polaris emulator: ``python -m handtool.devices.polaris --pty``.

The first line printed is the device path (``--pty``) or ``host:port``
(``--tcp``); then it serves until interrupted. ``handtool emulate polaris``
does the same through :func:`main`.
"""

from __future__ import annotations

import argparse
import sys

import numpy as np

from ...timeseries import Stream
from .._emulation import add_transport_arguments, serve_forever, transport_options
from ._emulator import PolarisEmulator


def load_poses(path: str) -> Stream:
    """A ``polaris`` stream from an ``.npz`` file: ``host_ns``, ``counter``
    (optional) and ``<tool>/quaternion``, ``<tool>/translation``... arrays."""
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    host_ns = arrays.pop("host_ns")
    counter = arrays.pop("counter", np.arange(len(host_ns)))
    return Stream(name="polaris", host_ns=host_ns, counter=counter, fields=arrays)


def main(argv: list[str] | None = None) -> int:
    """Parse arguments, start the emulator and serve until interrupted."""
    parser = argparse.ArgumentParser(
        prog="python -m handtool.devices.polaris", description=__doc__
    )
    add_transport_arguments(parser)
    parser.add_argument("--poses", help=".npz file of a 'polaris' stream to play back")
    parser.add_argument(
        "--firmware", default="Polaris Spectra Rev 010", help="VER freeze tag"
    )
    parser.add_argument("--frame-rate", type=float, default=60.0)
    parser.add_argument(
        "--keep-state",
        action="store_true",
        help="keep the CAPI state when a client leaves",
    )
    args = parser.parse_args(argv)
    emulator = PolarisEmulator(
        poses=load_poses(args.poses) if args.poses else None,
        firmware=args.firmware,
        frame_rate=args.frame_rate,
        reset_on_disconnect=not args.keep_state,
    )
    transport, options = transport_options(args)
    return serve_forever(emulator, transport, **options)


if __name__ == "__main__":
    sys.exit(main())
