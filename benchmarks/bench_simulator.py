"""The synthetic surgeon: one hour of every device stream, against the 5 s target.

Peers side by side, in one process, on one core:

- ``simulate_session(duration_s=3600)``: the IMU (12 x 100 Hz), HX711
  (80 Hz) and Polaris (60 Hz) streams of an hour, against the 5 s target and
  against real time;
- its ground truth on the 100 Hz grid (computed lazily, on first access);
- ``make_hand_tool_dataset()`` (the default ~10,000 rows);
- the forward kinematics the streams need, the numpy kernels
  (``HandModel.segment_quaternions``) against the same tree walked with
  scipy's Rotation (the tests' oracle), per sample.

Run with ``python -m benchmarks simulator``.
"""

from __future__ import annotations

import os
import time

import numpy as np

from benchmarks._util import pin_one_core, print_table

TARGET_S = 5.0


def _scipy_fk(model, angles):
    """The hand model's forward kinematics through scipy's Rotation (the oracle)."""
    from scipy.spatial.transform import Rotation

    plan = model.kinematic_plan
    n = len(angles)
    rots = [None] * model.n_sensors
    rots[plan.order[0]] = Rotation.identity(n)
    rel = {}
    for edge in plan.edges:
        euler = np.zeros((n, 3))
        for k, col in enumerate(edge.columns):
            if col >= 0:
                euler[:, k] = angles[:, col]
        rel[edge.child] = Rotation.from_euler(edge.seq, euler, degrees=True)
    for i in plan.order[1:]:
        parent = rots[plan.parents[i]]
        rots[i] = parent * rel[i] if i in rel else parent
    return np.stack([r.as_quat(canonical=True, scalar_first=True) for r in rots], 1)


def _best(fn, repeat: int) -> float:
    return _best2(fn, repeat)[0]


def _best2(fn, repeat: int) -> tuple[float, float]:
    """Best wall time and best CPU time (s) of ``repeat`` calls.

    On a shared machine the wall time on one core includes waiting for other
    processes; the CPU time of this process does not.
    """
    wall = cpu = np.inf
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu


def main() -> None:
    pin_one_core()
    from handtool.datasets import make_hand_tool_dataset, simulate_session
    from handtool.hand import default_hand_model

    simulate_session(duration_s=10.0, random_state=0)  # warm imports and caches
    hour, hour_cpu = _best2(
        lambda: simulate_session(duration_s=3600.0, random_state=0), repeat=3
    )
    session = simulate_session(duration_s=3600.0, random_state=0)
    sizes = {k: len(v) for k, v in session.streams.items()}
    t0, c0 = time.perf_counter(), time.process_time()
    _ = session.truth.targets
    truth, truth_cpu = time.perf_counter() - t0, time.process_time() - c0
    dataset, dataset_cpu = _best2(
        lambda: make_hand_tool_dataset(random_state=0), repeat=3
    )
    rows = [
        {
            "what": "simulate_session, 1 h, all streams",
            "seconds": f"{hour:.2f}",
            "cpu s": f"{hour_cpu:.2f}",
            "vs target": f"{hour / TARGET_S:.2f} x 5 s",
            "vs real time": f"{3600.0 / hour:.0f}x faster",
        },
        {
            "what": "  its truth on the 100 Hz grid (lazy)",
            "seconds": f"{truth:.2f}",
            "cpu s": f"{truth_cpu:.2f}",
            "vs target": "",
            "vs real time": f"{3600.0 / truth:.0f}x faster",
        },
        {
            "what": "make_hand_tool_dataset() default",
            "seconds": f"{dataset:.3f}",
            "cpu s": f"{dataset_cpu:.3f}",
            "vs target": "",
            "vs real time": "",
        },
    ]
    print_table(rows, ["what", "seconds", "cpu s", "vs target", "vs real time"])
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    print(
        f"  (best of 3; load average {load:.1f}: wall time includes waiting for other processes)"
    )
    print(
        "  samples: "
        + ", ".join(f"{k} {v:,}" for k, v in sizes.items())
        + f"  ({sizes['imu'] * 12:,} IMU quaternions)"
    )

    model = default_hand_model()
    n = 20_000
    angles = np.random.default_rng(0).uniform(-40.0, 40.0, (n, model.n_joints))
    ours = _best(lambda: model.segment_quaternions(angles), repeat=5)
    scipy_fk = _best(lambda: _scipy_fk(model, angles), repeat=3)
    print()
    print_table(
        [
            {
                "forward kinematics": "numpy kernels (HandModel)",
                "us/sample": f"{ours / n * 1e6:.2f}",
                "ratio": "1.00",
            },
            {
                "forward kinematics": "scipy Rotation (oracle)",
                "us/sample": f"{scipy_fk / n * 1e6:.2f}",
                "ratio": f"{scipy_fk / ours:.1f}",
            },
        ],
        ["forward kinematics", "us/sample", "ratio"],
    )


if __name__ == "__main__":
    main()
