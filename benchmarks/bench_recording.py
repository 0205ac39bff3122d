"""Recording: what the Recorder costs on top of reading the devices, per device.

The glove board (12 IMUs at 100 Hz + HX711 at 80 Hz, over a pty) and the
Polaris (60 Hz, over TCP) are emulated in a separate process, so their CPU
does not count; this process opens them with the production drivers and,
side by side for the same number of seconds each:

- reads both devices in one thread each and throws the frames away (the
  cost of the drivers alone, the floor);
- records them with the Recorder as ``handtool record`` does (protobuf
  device streams, float32, zstd chunks flushed twice a second);
- the same with a live view (``record --live``: the Foxglove views computed
  at full rate and published; no client connected);
- the same with the Foxglove views also in the file, 10 per second
  (``view_rate=10``).

The extra CPU of a Recorder over the drivers alone, divided by the number of
devices, is what recording adds per device, against the 5 % target; the
file size per hour of each is against the 100 MB target for the three
devices (the glove's IMUs, its HX711 jaw gauge, the Polaris). Then
``read_session`` of the default file, against real time.

Run with ``python -m benchmarks recording``.
"""

from __future__ import annotations

import subprocess
import sys
import tempfile
import textwrap
import threading
import time
from pathlib import Path

from benchmarks._util import pin_one_core, print_table

SECONDS = 10.0
TARGET_PCT = 5.0
TARGET_MB_PER_HOUR = 100

_EMULATORS = """
import sys, time
from handtool.datasets import simulate_session
from handtool.devices.imu_board import BoardEmulator
from handtool.devices.polaris import PolarisEmulator
s = simulate_session(duration_s=60.0, random_state=0)
board = BoardEmulator(imu=s.streams["imu"], hx711=s.streams["hx711"])
camera = PolarisEmulator.from_session(s, reset_delay=0.0)
with board.serve_pty() as b, camera.serve_tcp() as c:
    print(board.server.device_url("imu-board"), flush=True)
    print(camera.server.device_url("polaris"), flush=True)
    sys.stdin.read()
"""


def _open(urls, roms):
    from handtool.devices.imu_board import IMUBoard
    from handtool.devices.polaris import Polaris

    board = IMUBoard(urls[0]).open()
    camera = Polaris(urls[1], tools=roms, init_delay=0, comm_delay=0.005).open()
    return {"imu-board": board, "polaris": camera}


def _drivers_only(devices) -> tuple[float, float, int]:
    stop = threading.Event()
    counts = dict.fromkeys(devices, 0)

    def loop(name, dev):
        while not stop.is_set():
            frame = dev.read(timeout=0.1)
            if frame is not None:
                frame.stream_records()
                counts[name] += 1

    threads = [
        threading.Thread(target=loop, args=kv, daemon=True) for kv in devices.items()
    ]
    t0, c0 = time.perf_counter(), time.process_time()
    for t in threads:
        t.start()
    time.sleep(SECONDS)
    stop.set()
    for t in threads:
        t.join()
    return time.perf_counter() - t0, time.process_time() - c0, sum(counts.values())


def _recorder(
    devices, path: Path, live: bool = False, **options
) -> tuple[float, float, int]:
    from handtool.recording import LiveView, Recorder

    view = LiveView(port=0).start() if live else None
    rec = Recorder(devices, path, overwrite=True, live=view, **options)
    t0, c0 = time.perf_counter(), time.process_time()
    rec.start()
    time.sleep(SECONDS)
    status = rec.stop()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    if view is not None:
        view.close()
    return wall, cpu, status.messages


def main() -> None:
    pin_one_core()
    from handtool.devices.polaris import synthetic_rom
    from handtool.recording import read_session

    tmp = Path(tempfile.mkdtemp())
    roms = {}
    for name in ("wrist", "tool"):
        (tmp / f"{name}.rom").write_bytes(synthetic_rom(name))
        roms[name] = str(tmp / f"{name}.rom")
    emu = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(_EMULATORS)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        urls = [emu.stdout.readline().strip(), emu.stdout.readline().strip()]
        devices = _open(urls, roms)
        try:
            time.sleep(1.0)  # let both settle into streaming
            runs = [("drivers alone, frames discarded", _drivers_only(devices))]
            files = {}
            for label, name, options in (
                ("Recorder (handtool record)", "a.mcap", {}),
                ("Recorder + live view", "b.mcap", {"live": True}),
                ("Recorder, views in the file", "c.mcap", {"view_rate": 10.0}),
            ):
                runs.append((label, _recorder(devices, tmp / name, **options)))
                files[label] = tmp / name
        finally:
            for dev in devices.values():
                dev.close()
    finally:
        emu.stdin.close()
        emu.wait(10)
    base_pct = 100 * runs[0][1][1] / runs[0][1][0]
    rows = []
    for label, (wall, cpu, n) in runs:
        pct = 100 * cpu / wall
        added = (pct - base_pct) / len(devices)
        size = ""
        if label in files:
            span = read_session(files[label]).report.duration_s
            size = f"{files[label].stat().st_size / 1e6 / span * 3600:.0f}"
        rows.append(
            {
                "what": label,
                "seconds": f"{wall:.1f}",
                "cpu %": f"{pct:.1f}",
                "added per device": ""
                if label.startswith("drivers")
                else f"{added:+.2f} %",
                "vs 5 %": ""
                if label.startswith("drivers")
                else f"{added / TARGET_PCT:.2f}x",
                "frames or messages": f"{n:,}",
                "MB per hour": size,
            }
        )
    print_table(
        rows,
        [
            "what",
            "seconds",
            "cpu %",
            "added per device",
            "vs 5 %",
            "frames or messages",
            "MB per hour",
        ],
    )
    size = (tmp / "a.mcap").stat().st_size
    t0, c0 = time.perf_counter(), time.process_time()
    rec = read_session(tmp / "a.mcap")
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    span = rec.report.duration_s
    print(
        f"file: {size / 1e6:.2f} MB for {span:.1f} s ({size / 1e6 / span * 3600:.0f} MB per hour, "
        f"target {TARGET_MB_PER_HOUR} MB); read_session: {cpu:.2f} s CPU ({wall:.2f} s wall) for {rec.report.messages:,} messages, "
        f"{span / cpu:.0f}x real time"
    )


if __name__ == "__main__":
    main()
