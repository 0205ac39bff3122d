"""Device-level streams: what the glove board and the Polaris would send.

Each device samples on its own clock (:class:`DeviceClock`), so every stream
has its own instants; the motion is read at exactly those instants. The
host receipt times add each transport's latency and jitter.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .._quaternion import (
    Components,
    axis_mul_components,
    mul_components,
    qaxis,
    qcanonical,
    qexp,
    qmul,
)
from ..timeseries import Stream
from ._hardware import HX711_MAX, HX711_MIN, DeviceClock, JawGauge
from ._kinematics import (
    segment_components,
    segment_quaternions,
    small_rotation,
    stack_components,
)
from ._model import SessionModel
from ._signals import UniformSpline, chunks, lowpass_noise, n_control_points

Q14 = float(1 << 14)
#: NDI port status of an enabled, initialised, occupied port.
PORT_OK = 0x01 | 0x10 | 0x20
TOOLS = ("wrist", "tool")
# Share of the IMU orientation error variance that is common to every sensor
# (field and fusion errors seen by the whole glove), individual and slow,
# and white.
_IMU_SHARES = (0.7, 0.2, 0.1)
_IMU_TAUS_S = (3.0, 1.0)
_IMU_KNOT_S = 0.1
# Sensors whose NDOF heading jumps near the steel instrument.
_NEAR_TOOL = ("ff_middle", "ff_distal", "th_proximal", "th_distal", "mf_distal")


@dataclass(frozen=True)
class IMUOptions:
    mode: str  # "ndof" or "imu"
    noise_deg: float
    heading_deg: NDArray[np.float64]  # (n_sensors,) IMU-mode heading offsets
    heading_drift_deg_per_min: NDArray[np.float64]
    dropout_per_min: float
    magnetic_jumps_per_min: float


class IMUError:
    """World-frame orientation error of each IMU, readable at any instants.

    The error's variance splits into a part shared by the whole glove (field
    and fusion errors: slow, time scale 3 s), a slow part of each sensor's
    own (1 s) and white noise per sample; ``noise_deg`` is the RMS angle of
    the sum. The slow parts are B-splines over filtered noise, so the error
    does not depend on the frame rate it is read at.
    """

    def __init__(
        self,
        rng: np.random.Generator,
        n_sensors: int,
        duration_s: float,
        noise_deg: float,
    ) -> None:
        r_slow, self._white = rng.spawn(2)
        self.n_sensors = int(n_sensors)
        self.sd = np.radians(noise_deg) * np.sqrt(np.array(_IMU_SHARES) / 3.0)
        m = n_control_points(duration_s + 1.0, _IMU_KNOT_S)
        rate = 1.0 / _IMU_KNOT_S
        coef = np.empty((m, 3 + 3 * self.n_sensors))
        for cols, tau, sd in (
            (slice(0, 3), _IMU_TAUS_S[0], self.sd[0]),
            (slice(3, None), _IMU_TAUS_S[1], self.sd[1]),
        ):
            width = coef[:, cols].shape[1]
            coef[:, cols] = sd * lowpass_noise(
                r_slow,
                m,
                width,
                rate=rate,
                cutoff_hz=1.0 / (2.0 * np.pi * tau),
                order=1,
            )
        self.spline = UniformSpline(coef, _IMU_KNOT_S)

    def components(self, t: NDArray[np.float64]) -> list[Components]:
        """Error rotations per sensor as (w, x, y, z) component arrays."""
        n, ns = t.shape[0], self.n_sensors
        slow = self.spline(t).T  # (3 + 3 ns, n)
        white = self._white.standard_normal((ns, 3, n))
        white *= self.sd[2]
        out = []
        for i in range(ns):
            v = slow[:3] + slow[3 + 3 * i : 6 + 3 * i] + white[i]
            out.append(small_rotation(v[0], v[1], v[2]))
        return out

    def __call__(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """Error rotations (n, n_sensors, 4), w-first, to multiply on the left."""
        return stack_components(self.components(t), t.shape[0])  # type: ignore[arg-type]


def host_times(
    rng: np.random.Generator,
    t: NDArray[np.float64],
    clock: DeviceClock,
    host_t0_ns: int,
) -> NDArray[np.int64]:
    """Host receipt times (int64 ns) of samples taken at true times ``t``."""
    n = t.shape[0]
    jitter = clock.jitter_s * (rng.exponential(1.0, n) - 1.0)
    delay = np.maximum(clock.latency_s + jitter, 0.0)
    ns = host_t0_ns + np.round((t + delay) * 1e9).astype(np.int64)
    return np.maximum.accumulate(ns) if n else ns


def sample_counters(
    clock: DeviceClock, duration_s: float, rate_hz: float
) -> NDArray[np.int64]:
    """Counters ``k`` of the samples whose instants ``k / rate`` fall in the session."""
    first = int(np.ceil(clock.device_time(0.0) * rate_hz - 1e-9))
    last = int(np.ceil(clock.device_time(duration_s) * rate_hz - 1e-9))
    return np.arange(first, max(first, last), dtype=np.int64)


def imu_stream(
    model: SessionModel,
    clock: DeviceClock,
    options: IMUOptions,
    rng: np.random.Generator,
    host_t0_ns: int,
) -> tuple[Stream, NDArray[np.float64], NDArray[np.float64]]:
    """The 12 BNO055 quaternions at the board's frame rate.

    Returns the stream, the true instants of its frames and the noise-free
    raw static-pose quaternions (n_sensors, 4) a perfect capture would give.
    """
    hm = model.hand_model
    ns = hm.n_sensors
    counter = sample_counters(clock, model.duration_s, clock.rate_hz)
    device_s = counter / clock.rate_hz
    t = clock.true_time(device_s)
    n = t.shape[0]
    r_error, r_head = rng.spawn(2)
    error = IMUError(r_error, ns, model.duration_s, options.noise_deg)
    heading = _heading(options, hm.sensor_names, t, r_head)
    quant = np.empty((n, ns, 4))
    identity = np.array([1.0, 0.0, 0.0, 0.0])
    for lo, hi in chunks(n):
        tc = t[lo:hi]
        mo = model.motion.evaluate(tc)
        segs = segment_components(hm, mo["joints"], mo["q_forearm"])
        errs = error.components(tc)
        if heading is not None:
            half = 0.5 * np.radians(heading[lo:hi])
            cos, sin = np.cos(half), np.sin(half)
        for i in range(ns):
            seg = segs[i]
            if seg is None:
                seg = tuple(np.full(hi - lo, v) for v in identity)
            q = mul_components(errs[i], seg)  # type: ignore[arg-type]
            if heading is not None:
                q = axis_mul_components(q, "z", cos[:, i], sin[:, i], right=False)
            q = mul_components(q, tuple(model.imu_mounting[i]))  # type: ignore[arg-type]
            sign = np.where(q[0] < 0.0, -Q14, Q14)
            for k in range(4):
                quant[lo:hi, i, k] = np.clip(np.round(q[k] * sign), -32768, 32767)
    quant /= Q14

    valid = np.ones((n, ns), dtype=bool)
    if options.dropout_per_min > 0 and n:
        valid = ~_events(rng, n, ns, clock.rate_hz, options.dropout_per_min, (1, 5))
    quant[~valid] = np.nan
    calib = _calibration(rng, device_s, ns, options.mode, clock.rate_hz)
    calib[~valid] = 0
    # The static pose: every joint zero, forearm resting flat.
    static0 = segment_quaternions(
        hm, np.zeros((1, hm.n_joints)), model.motion.q_flat[None]
    )[0]
    t_static = 0.5 * model.motion.static_pose_s
    head0 = _heading(options, hm.sensor_names, np.array([t_static]), None)
    if head0 is not None:
        static0 = qmul(qaxis("z", np.radians(head0[0])), static0)
    static_pose = qcanonical(qmul(static0, model.imu_mounting))

    stream = Stream(
        name="imu",
        host_ns=host_times(rng, t, clock, host_t0_ns),
        counter=counter,
        fields={
            "quaternion": quant,
            "calibration": calib,
            "valid": valid,
            "device_time_us": np.round(device_s * 1e6).astype(np.int64),
        },
        units={
            "quaternion": "1",
            "calibration": "1",
            "valid": "1",
            "device_time_us": "us",
        },
        meta={
            "rate_hz": clock.rate_hz,
            "mode": options.mode,
            "sensors": list(hm.sensor_names),
            "quaternion_order": "wxyz",
            "source": "handtool.datasets.simulate_session",
        },
    )
    return stream, t, static_pose


def _heading(
    options: IMUOptions,
    sensors: tuple[str, ...],
    t: NDArray[np.float64],
    rng: np.random.Generator | None,
) -> NDArray[np.float64] | None:
    """Per-sensor heading error (n, n_sensors) degrees about world z, or None."""
    ns = len(sensors)
    if options.mode == "imu":
        head = options.heading_deg[None, :] + options.heading_drift_deg_per_min[
            None, :
        ] * (t[:, None] / 60.0)
    else:
        head = np.zeros((t.shape[0], ns))
    if (
        options.magnetic_jumps_per_min > 0
        and rng is not None
        and options.mode == "ndof"
    ):
        duration = float(t[-1]) if t.size else 0.0
        for name in _NEAR_TOOL:
            if name not in sensors:
                continue
            i = sensors.index(name)
            n_jumps = rng.poisson(options.magnetic_jumps_per_min * duration / 60.0)
            for t0, step in zip(
                rng.uniform(0, duration, n_jumps),
                rng.normal(0.0, 4.0, n_jumps),
                strict=True,
            ):
                after = t >= t0
                head[after, i] += step * np.exp(-(t[after] - t0) / 5.0)
    if options.mode == "ndof" and not np.any(head):
        return None
    return head


def _events(
    rng: np.random.Generator,
    n: int,
    ns: int,
    rate_hz: float,
    per_min: float,
    lengths: tuple[int, int],
) -> NDArray[np.bool_]:
    """(n, ns) mask of short events at Poisson times, ``lengths`` frames long."""
    mask = np.zeros((n, ns), dtype=bool)
    minutes = n / rate_hz / 60.0
    for i in range(ns):
        k = rng.poisson(per_min * minutes)
        starts = rng.integers(0, max(n, 1), k)
        for s, length in zip(
            starts, rng.integers(lengths[0], lengths[1] + 1, k), strict=True
        ):
            mask[s : s + length, i] = True
    return mask


def _calibration(
    rng: np.random.Generator,
    device_s: NDArray[np.float64],
    ns: int,
    mode: str,
    rate_hz: float,
) -> NDArray[np.uint8]:
    """BNO055 CALIB_STAT levels (sys, gyro, accel, mag), rising after power-up.

    Each subsystem reaches level 3 some seconds after the board's power-up
    (device time 0); ``sys`` follows the weakest and now and then drops a
    level for a moment, as the real chip's does.
    """
    n = device_s.shape[0]
    ready = np.stack(
        [
            rng.uniform(0.5, 3.0, ns),
            rng.uniform(2.0, 10.0, ns),
            rng.uniform(5.0, 25.0, ns),
        ],
        axis=1,
    )  # gyro, accel, mag
    out = np.full((n, ns, 4), 3, dtype=np.uint8)
    # Only the first seconds after power-up need the ramp.
    m = int(np.searchsorted(device_s, ready.max()))
    level = np.clip(
        np.floor(3.0 * device_s[:m, None, None] / ready[None]), 0, 3
    ).astype(np.uint8)
    out[:m, :, 1:] = level
    if mode == "imu":
        out[:, :, 3] = 0
        out[:m, :, 0] = np.minimum(level[:, :, 0], level[:, :, 1])
    else:
        out[:m, :, 0] = level.min(axis=2)
    # Brief drops of sys by one level (about one per sensor per minute).
    drops = _events(
        rng,
        n,
        ns,
        rate_hz,
        1.0,
        (max(1, int(0.2 * rate_hz)), max(1, int(1.0 * rate_hz))),
    )
    sys = out[:, :, 0]
    sys[drops & (sys > 0)] -= 1
    return out


def hx711_stream(
    model: SessionModel,
    board: DeviceClock,
    hx: DeviceClock,
    gauge: JawGauge,
    imu_t: NDArray[np.float64],
    imu_host_ns: NDArray[np.int64],
    rng: np.random.Generator,
) -> tuple[Stream, NDArray[np.float64]]:
    """HX711 raw counts, stamped on the board clock when the MCU reads them.

    A conversion integrates over one sample period; the value stands for the
    jaw at the period's midpoint. The MCU reads it up to 0.5 ms after it is
    ready and sends it with the next board frame, which sets its host time.
    Returns the stream and the true measurement instants.
    """
    counter = sample_counters(hx, model.duration_s, hx.rate_hz)
    t_ready = hx.true_time(counter / hx.rate_hz)
    t_meas = t_ready - 0.5 / hx.rate_hz
    t_read = t_ready + rng.uniform(0.0, 5e-4, t_ready.shape[0])
    frame = np.searchsorted(imu_t, t_read, side="left")
    keep = (frame < imu_t.shape[0]) & (t_meas >= 0.0)
    counter, t_meas, t_read, frame = (
        counter[keep],
        t_meas[keep],
        t_read[keep],
        frame[keep],
    )
    jaw = model.jaw(t_meas)
    counts = gauge.counts(jaw) + gauge.noise_counts * rng.standard_normal(jaw.shape[0])
    counts = np.clip(np.round(counts), HX711_MIN, HX711_MAX).astype(np.int32)
    stream = Stream(
        name="hx711",
        host_ns=imu_host_ns[frame],
        counter=counter,
        fields={
            "counts": counts,
            "device_time_us": np.round(board.device_time(t_read) * 1e6).astype(
                np.int64
            ),
        },
        units={"counts": "counts", "device_time_us": "us"},
        meta={
            "rate_hz": hx.rate_hz,
            "clock": "board",
            "source": "handtool.datasets.simulate_session",
        },
    )
    return stream, t_meas


def occlusion_mask(
    rng: np.random.Generator, t: NDArray[np.float64], per_min: float, median_s: float
) -> NDArray[np.bool_]:
    """True where a marker is hidden: gaps of lognormal length at Poisson times."""
    hidden = np.zeros(t.shape[0], dtype=bool)
    if per_min <= 0 or t.size == 0:
        return hidden
    span = float(t[-1] - t[0])
    k = rng.poisson(per_min * span / 60.0)
    starts = rng.uniform(t[0], t[-1], k)
    lengths = np.clip(median_s * np.exp(0.7 * rng.standard_normal(k)), 1.0 / 60.0, 3.0)
    lo = np.searchsorted(t, starts)
    hi = np.searchsorted(t, starts + lengths)
    for a, b in zip(lo, np.maximum(hi, lo + 1), strict=True):
        hidden[a:b] = True
    return hidden


def polaris_stream(
    model: SessionModel,
    clock: DeviceClock,
    rng: np.random.Generator,
    host_t0_ns: int,
    *,
    translation_noise_mm: float,
    rotation_noise_deg: float,
    occlusion_per_min: tuple[float, float],
    occlusion_median_s: float,
) -> tuple[Stream, NDArray[np.float64]]:
    """Wrist and tool marker poses in the camera frame at the camera's rate."""
    counter = sample_counters(clock, model.duration_s, clock.rate_hz)
    t = clock.true_time(counter / clock.rate_hz)
    n = t.shape[0]
    kin = model.kinematics(t, segments=False, angles=False, jaw=False)
    fields: dict[str, NDArray] = {}
    units: dict[str, str] = {}
    for tool, per_min in zip(TOOLS, occlusion_per_min, strict=True):
        q = kin[f"{tool}_q"]
        p = kin[f"{tool}_p"]
        rot = rng.normal(0.0, np.radians(rotation_noise_deg) / np.sqrt(3.0), (n, 3))
        q = qcanonical(qmul(q, qexp(rot)))
        p = p + rng.normal(0.0, translation_noise_mm / np.sqrt(3.0), (n, 3))
        err = np.abs(rng.normal(0.6, 0.15, n)) * translation_noise_mm
        hidden = occlusion_mask(rng, t, per_min, occlusion_median_s) | ~np.isfinite(
            q
        ).all(axis=1)
        q[hidden] = np.nan
        p[hidden] = np.nan
        err[hidden] = np.nan
        fields[f"{tool}/quaternion"] = q
        fields[f"{tool}/translation"] = p
        fields[f"{tool}/error"] = err
        fields[f"{tool}/status"] = np.full(n, PORT_OK, dtype=np.uint32)
        units.update(
            {
                f"{tool}/quaternion": "1",
                f"{tool}/translation": "mm",
                f"{tool}/error": "mm",
                f"{tool}/status": "1",
            }
        )
    stream = Stream(
        name="polaris",
        host_ns=host_times(rng, t, clock, host_t0_ns),
        counter=counter,
        fields=fields,
        units=units,
        meta={
            "rate_hz": clock.rate_hz,
            "tools": list(TOOLS),
            "quaternion_order": "wxyz",
            "frame": "camera",
            "source": "handtool.datasets.simulate_session",
        },
    )
    return stream, t
