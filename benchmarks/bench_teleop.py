"""Teleoperation latency: frame receipt to UDP datagram sent, on one core.

The board emulator runs in a child process on a pty (pinned to another core
where there is one), streaming at 100 Hz, and the same child receives the
datagrams, as a robot's driver would; this process, pinned to one core,
reads it with the production driver and runs the Teleoperator with the
study's Pipeline (JointAngles -> StandardScaler -> 2x20 DFNN -> target
scaling) two ways side by side: through ``make_stepper`` and through
``predict`` on a one-row array. Target: stepper p99 under 1 ms.
"""

from __future__ import annotations

import multiprocessing as mp
import os
import socket

import numpy as np

from benchmarks._util import print_table

DURATION_S = 15.0
RATE_HZ = 100.0


def _serve(conn, stop, rate_hz):
    if hasattr(os, "sched_setaffinity"):
        cores = sorted(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cores[-1]})
    from handtool.devices.imu_board import BoardEmulator

    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(0.1)
    with BoardEmulator(rate_hz=rate_hz, seed=0).serve_pty() as path:
        conn.send((path, rx.getsockname()[1]))
        received = 0
        while not stop.is_set():
            try:
                rx.recv(4096)
                received += 1
            except TimeoutError:
                pass
        conn.send(received)
    rx.close()


def _fitted_pipeline():
    from handtool.devices.imu_board import demo_streams
    from handtool.estimators import make_study_pipeline
    from handtool.preprocessing import JointAngles

    imu, _ = demo_streams()
    X = imu["quaternion"].reshape(len(imu), -1)
    angles = JointAngles().fit_transform(X)
    y = np.c_[
        angles[:, :3] @ [[1.0, 0.2, 0.0], [0.0, 1.0, 0.3], [0.1, 0.0, 1.0]],
        np.clip(angles[:, 8], 0, 30),
    ]
    model = make_study_pipeline("dfnn", joint_angles=True, max_epochs=5, random_state=0)
    return model.fit(X, y), X


class _PredictPeer:
    """The naive loop: ``predict`` on a (1, 48) array per frame."""

    def __init__(self, model):
        self.model = model

    def step(self, row):
        return self.model.predict(row[None])[0]


def main() -> None:
    from handtool.devices.imu_board import IMUBoard
    from handtool.streaming import make_stepper
    from handtool.teleop import Teleoperator, UDPSink

    model, X = _fitted_pipeline()
    stepper = make_stepper(model)
    np.testing.assert_allclose(stepper.step(X[0]), model.predict(X[:1])[0], atol=1e-5)

    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    stop = ctx.Event()
    proc = ctx.Process(target=_serve, args=(child, stop, RATE_HZ), daemon=True)
    proc.start()
    path, udp_port = parent.recv()
    if hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, {sorted(os.sched_getaffinity(0))[0]})
    import torch

    torch.set_num_threads(1)

    rows = []
    try:
        for name, peer in (
            ("make_stepper", stepper),
            ("predict per frame", _PredictPeer(model)),
        ):
            with (
                IMUBoard(f"imu-board://{path}") as board,
                UDPSink(port=udp_port) as sink,
            ):
                board.read(timeout=2.0)
                stats = Teleoperator(board, peer, sink).run(duration_s=DURATION_S)
            rows.append(
                {
                    "peer": name,
                    "frames": stats.frames,
                    "rate (Hz)": f"{stats.input_rate_hz:.1f}",
                    "p50 (us)": f"{stats.latency_us(50):.0f}",
                    "p99 (us)": f"{stats.latency_us(99):.0f}",
                    "max (us)": f"{np.max(stats.latencies_ns) / 1e3:.0f}",
                    "held": stats.held,
                    "dropped": stats.dropped,
                }
            )
    finally:
        stop.set()
        received = parent.recv() if parent.poll(5) else "?"
        proc.join(5)
    print(
        f"board emulator at {RATE_HZ:g} Hz on a pty, {DURATION_S:g} s per peer, one core; "
        f"{received} datagrams received by the child process"
    )
    print_table(rows, list(rows[0]))
    ratio = float(rows[1]["p99 (us)"]) / float(rows[0]["p99 (us)"])
    print(
        f"p99 ratio predict/stepper: {ratio:.1f}x; stepper p99 {rows[0]['p99 (us)']} us vs target 1000 us"
    )


if __name__ == "__main__":
    main()
