"""Calibrate the needle holder's jaw gauge: HX711 counts -> jaw angle in degrees.

Set the jaw to each angle with a gauge block when asked; the counts at each
angle are recorded and a monotone curve (PCHIP) is fitted through them.

Real board::

    python examples/calibrate_jaw.py --board imu-board:///dev/ttyACM0 -o jaw.json

No hardware: the emulated board plays a simulated strain gauge, and the
"operator" sets the simulated jaw at each prompt::

    python examples/calibrate_jaw.py --simulate
"""

from __future__ import annotations

import argparse
import time

import numpy as np

import handtool.devices
from handtool.calibration import JawCalibration, calibrate_jaw, capture_hx711
from handtool.datasets import JawGauge
from handtool.timeseries import Stream


def gauge_stream(gauge: JawGauge, angle: float, imu: Stream, *, start: int) -> Stream:
    """HX711 samples of a jaw held at ``angle``, on the board clock of ``imu``."""
    t0, t1 = int(imu["device_time_us"][0]), int(imu["device_time_us"][-1])
    t_us = np.arange(t0, t1, 12_500)  # 80 Hz on the board clock
    n = len(t_us)
    rng = np.random.default_rng(start)
    counts = np.round(gauge.counts(angle) + rng.normal(0.0, gauge.noise_counts, n))
    return Stream(
        "hx711",
        host_ns=t_us * 1000,
        counter=start + np.arange(n),
        fields={"counts": counts.astype(np.int32), "device_time_us": t_us},
    )


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument(
        "--board", help="glove board URL, e.g. imu-board:///dev/ttyACM0"
    )
    parser.add_argument(
        "--simulate",
        action="store_true",
        help="use the emulated board and a simulated gauge",
    )
    parser.add_argument(
        "--angles", default="0,10,20,30", help="gauge-block angles in degrees"
    )
    parser.add_argument(
        "--samples", type=int, default=40, help="HX711 samples per angle"
    )
    parser.add_argument("-o", "--output", default="jaw.json")
    args = parser.parse_args(argv)
    angles = [float(a) for a in args.angles.split(",")]

    if args.simulate:
        from _simulated import emulated_rig

        gauge = JawGauge(
            offset=-85_000.0, gain=2600.0, nonlinearity=0.05, noise_counts=25.0
        )
        with emulated_rig(20.0, tracker=False) as rig:
            emulator = rig.board
            imu = rig.session.streams["imu"]
            emulator.set_streams(hx711=gauge_stream(gauge, angles[0], imu, start=0))
            asked = []

            def operator(message: str) -> None:
                # what a person does at the prompt: set the jaw, press Enter
                print(message)
                asked.append(message)
                angle = angles[len(asked) - 1]
                emulator.set_streams(
                    hx711=gauge_stream(gauge, angle, imu, start=10_000 * len(asked))
                )
                time.sleep(0.05)

            with handtool.devices.open(rig.board_url) as board:
                jaw = calibrate_jaw(
                    board, angles, n_samples=args.samples, prompt=operator
                )
                held = capture_hx711(board, 20)  # the jaw is left at the last angle
        truth = np.linspace(angles[0], angles[-1], 7)
        err = np.abs(jaw.apply(gauge.counts(truth)) - truth).max()
        print(f"largest error against the simulated gauge: {err:.3f} deg")
        print(
            f"the jaw left at {angles[-1]:g} deg reads {np.median(jaw.apply(held)):.2f} deg"
        )
    elif args.board:
        with handtool.devices.open(args.board) as board:
            jaw = calibrate_jaw(
                board, angles, n_samples=args.samples
            )  # prompts on the terminal
    else:
        parser.error("give --board URL or --simulate")

    for angle, counts, spread in zip(jaw.angles, jaw.counts, jaw.spread, strict=True):
        print(f"  {angle:5.1f} deg  <- {counts:10.0f} counts (sd {spread:.0f})")
    path = jaw.save(args.output)
    assert JawCalibration.load(path) == jaw
    print(f"wrote {path}; use it with: handtool record --calibration {path} ...")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
