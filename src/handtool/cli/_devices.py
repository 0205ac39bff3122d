"""``handtool devices``: device plugins, serial ports, and a quick probe."""

from __future__ import annotations

import argparse
import time

from ._common import add_command, make_device

EXAMPLE = """\
handtool devices
handtool devices --probe imu-board:///dev/ttyACM0
handtool devices --probe "polaris:///dev/ttyUSB0" --tools wrist=wrist.rom,tool=tool.rom
"""


def register(subparsers: argparse._SubParsersAction) -> None:
    p = add_command(
        subparsers,
        "devices",
        help="list device plugins and serial ports; probe a device",
        description=(
            "List the device plugins handtool knows (entry-point group "
            "'handtool.devices'), whether each ships an emulator, and the serial "
            "ports of this machine. With --probe, open one device, print what it "
            "says about itself and read a few frames."
        ),
        example=EXAMPLE,
    )
    p.add_argument(
        "--probe", metavar="URL", help="open this device URL and read a few frames"
    )
    p.add_argument(
        "--tools", help="tracker tools for --probe: name=file.rom,... or 'emulated'"
    )
    p.add_argument(
        "--frames", type=int, default=5, help="frames to read with --probe (default 5)"
    )
    p.set_defaults(func=run)


def _ports() -> list[tuple[str, str]]:
    from serial.tools import list_ports

    return [(p.device, p.description or "") for p in sorted(list_ports.comports())]


def run(args: argparse.Namespace) -> int:
    from ..devices import registry, resolve

    if args.probe:
        return _probe(args)
    print("device plugins (entry-point group 'handtool.devices'):")
    for name, target in sorted(registry().items()):
        try:
            cls = resolve(name)
            emulator = "emulator" if getattr(cls, "emulator", None) else "no emulator"
            doc = (cls.__doc__ or "").strip().splitlines()[0] if cls.__doc__ else ""
        except Exception as err:
            emulator, doc = "cannot load", f"{type(err).__name__}: {err}"
        print(f"  {name:<12} {target:<45} {emulator:<12} {doc}")
    ports = _ports()
    print("serial ports:" if ports else "serial ports: none found")
    for device, description in ports:
        print(f"  {device:<20} {description}")
    print(
        "open one as e.g. imu-board:///dev/ttyACM0 or polaris:///dev/ttyUSB0; "
        "'handtool emulate imu-board' serves an emulated one."
    )
    return 0


def _probe(args: argparse.Namespace) -> int:
    device = make_device(args.probe, tools=args.tools)
    with device:
        info = device.info()
        print(f"plugin:   {info.plugin}")
        print(f"url:      {info.url}")
        print(f"firmware: {info.firmware or '-'}")
        for key, value in sorted(info.config.items()):
            text = repr(value)
            print(f"  {key}: {text if len(text) < 100 else text[:97] + '...'}")
        t0 = time.monotonic()
        got = 0
        for _ in range(max(args.frames, 0)):
            frame = device.read(timeout=2.0)
            if frame is None:
                print("no frame within 2 s")
                break
            got += 1
            print(f"frame counter={frame.counter} host_ns={frame.host_ns}")
        if got > 1:
            print(f"{got} frames in {time.monotonic() - t0:.2f} s")
        print(f"stats: {device.stats.as_dict()}")
    return 0
