"""Alignment: one hour of every device stream onto the 30 Hz grid, against 2 s.

Peers side by side, in one process, on one core, on the same simulated hour
(12 IMUs at 100 Hz, HX711 at 80 Hz, Polaris at 60 Hz):

- ``align_session``: clock models, glove-tracker lag, low-pass and Slerp onto
  the grid (the default), against the 2 s target;
- the same without the anti-alias low-pass, and without the lag estimate;
- the study's way (ROS ``ApproximateTime``: pair each Polaris frame with the
  IMU frame received nearest to it, within 100 ms, then take every other
  pair for 30 Hz), vectorised, as the floor of what pairing costs;
- ``build_dataset`` on the aligned session (targets, 48 quaternion columns).

Each row also shows what the speed buys: the lag error against the
simulator's truth and the RMS error of the tool's roll/pitch/yaw against
the noise-free truth. CPU time is this process's; on a shared machine the
wall time also counts waiting for other processes.

Run with ``python -m benchmarks alignment``.
"""

from __future__ import annotations

import time

import numpy as np

from benchmarks._util import pin_one_core, print_table

TARGET_S = 2.0
HOUR_S = 3600.0


def _best(fn, repeat: int):
    """Best wall and CPU seconds of ``repeat`` calls, and the last result."""
    wall = cpu = np.inf
    out = None
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        out = fn()
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu, out


def _approximate_time(session):
    """The study's pairing: nearest receipt time within 100 ms, no clocks."""
    imu, pol = session.streams["imu"], session.streams["polaris"]
    i = np.clip(np.searchsorted(imu.host_ns, pol.host_ns), 1, len(imu) - 1)
    left = np.abs(pol.host_ns - imu.host_ns[i - 1]) < np.abs(
        imu.host_ns[i] - pol.host_ns
    )
    i = np.where(left, i - 1, i)
    ok = np.abs(imu.host_ns[i] - pol.host_ns) < 100_000_000
    ok &= np.isfinite(pol["wrist/quaternion"]).all(axis=1) & np.isfinite(
        pol["tool/quaternion"]
    ).all(axis=1)
    keep = np.flatnonzero(ok)[::2]  # 60 Hz frames -> 30 Hz rows
    return (
        pol.host_ns[keep],
        imu["quaternion"][i[keep]],
        pol["wrist/quaternion"][keep],
        pol["tool/quaternion"][keep],
    )


def _rel_angles(wq, tq):
    from scipy.spatial.transform import Rotation

    from handtool.datasets import TOOL_EULER_SEQ

    rel = Rotation.from_quat(wq, scalar_first=True).inv() * Rotation.from_quat(
        tq, scalar_first=True
    )
    return rel.as_euler(TOOL_EULER_SEQ, degrees=True)


def _rmse(angles, truth_angles) -> float:
    from handtool.rotations import angle_difference

    ok = np.isfinite(truth_angles).all(axis=1) & np.isfinite(angles).all(axis=1)
    err = angle_difference(angles[ok], truth_angles[ok])
    return float(np.sqrt(np.mean(err**2)))


def main() -> None:
    pin_one_core()
    from handtool.alignment import align_session, build_dataset
    from handtool.alignment._dataset import _truth_targets
    from handtool.calibration import fit_jaw_calibration
    from handtool.datasets import simulate_session

    t0 = time.perf_counter()
    session = simulate_session(duration_s=HOUR_S, random_state=0)
    truth = session.truth
    print(
        f"simulated one hour in {time.perf_counter() - t0:.1f} s: "
        + ", ".join(f"{k} {len(v):,} samples" for k, v in session.streams.items())
    )
    align_session(simulate_session(duration_s=20.0, random_state=1))  # warm up

    rows = []
    latency = truth.clocks["board"].latency_s

    def truth_angles_at(t_ns):
        t = (np.asarray(t_ns) - truth.host_t0_ns) / 1e9 - latency
        return np.asarray(truth.evaluate(t)["tool_angles"])

    reference = None
    for label, kwargs in (
        ("align_session (default)", {}),
        ("  without the low-pass", {"lowpass_hz": None}),
        ("  without the lag estimate", {"lag": None}),
    ):
        wall, cpu, al = _best(lambda kw=kwargs: align_session(session, **kw), repeat=3)
        w, t = al.tools["wrist"], al.tools["tool"]
        angles = _rel_angles(
            np.where(w["mask"][:, None], w["quaternion"], [1.0, 0, 0, 0]),
            np.where(t["mask"][:, None], t["quaternion"], [1.0, 0, 0, 0]),
        )
        angles[~(w["mask"] & t["mask"])] = np.nan
        if kwargs.get("lowpass_hz", "auto") is None:
            want = truth_angles_at(al.t_ns)  # instantaneous truth
        else:
            want = _truth_targets(session, al)[:, :3]  # truth through the same filter
        lag_err = (
            "-" if al.lag is None else f"{(al.lag.lag_s - truth.lag_s) * 1e3:+.2f}"
        )
        rows.append(
            {
                "what": label,
                "wall s": f"{wall:.2f}",
                "cpu s": f"{cpu:.2f}",
                "vs 2 s": f"{cpu / TARGET_S:.2f}x",
                "vs default": "1.00" if reference is None else f"{cpu / reference:.2f}",
                "lag err ms": lag_err,
                "angles rmse deg": f"{_rmse(angles, want):.3f}",
            }
        )
        if reference is None:
            reference, aligned = cpu, al

    wall, cpu, (t_ns, _, wq, tq) = _best(lambda: _approximate_time(session), repeat=3)
    rows.append(
        {
            "what": "study's ApproximateTime pairing",
            "wall s": f"{wall:.2f}",
            "cpu s": f"{cpu:.2f}",
            "vs 2 s": f"{cpu / TARGET_S:.2f}x",
            "vs default": f"{cpu / reference:.2f}",
            "lag err ms": f"{-truth.lag_s * 1e3:+.2f}",
            "angles rmse deg": f"{_rmse(_rel_angles(wq, tq), truth_angles_at(t_ns)):.3f}",
        }
    )
    jaw = fit_jaw_calibration(truth.jaw_gauge.counts([0, 10, 20, 30]), [0, 10, 20, 30])
    wall, cpu, ds = _best(lambda: build_dataset(aligned, jaw_calibration=jaw), repeat=3)
    rows.append(
        {
            "what": f"build_dataset on it ({len(ds):,} rows)",
            "wall s": f"{wall:.2f}",
            "cpu s": f"{cpu:.2f}",
            "vs 2 s": "",
            "vs default": f"{cpu / reference:.2f}",
            "lag err ms": "",
            "angles rmse deg": "",
        }
    )
    print_table(
        rows,
        [
            "what",
            "wall s",
            "cpu s",
            "vs 2 s",
            "vs default",
            "lag err ms",
            "angles rmse deg",
        ],
    )
    verdict = "meets" if reference < TARGET_S else "MISSES"
    print(
        f"one hour aligned in {reference:.2f} s of CPU on one core: {verdict} the "
        f"{TARGET_S:g} s target ({HOUR_S / reference:,.0f}x real time); "
        f"lag {aligned.lag.lag_s * 1e3:.2f} ms (truth {truth.lag_s * 1e3:.2f} ms)"
    )


if __name__ == "__main__":
    main()
