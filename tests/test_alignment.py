"""Alignment maths on streams with a known truth: clocks, lag, resampling.

The synthetic sessions here are built in the test, with every clock
parameter known; the tests against the simulator's truth and the real
drivers are in ``test_alignment_e2e.py``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation, Slerp

from handtool.alignment import (
    align_session,
    estimate_lag,
    fit_clock,
    gaussian_sigma,
    make_grid,
    resample_linear,
    resample_orientation,
)
from handtool.exceptions import AlignmentError, DataWarning
from handtool.hand import default_hand_model
from handtool.timeseries import Stream

MODEL = default_hand_model()


def _rot(q: np.ndarray) -> Rotation:
    return Rotation.from_quat(q, scalar_first=True)


# ------------------------------------------------------------------ clocks
def _clock_stream(n, *, drift_ppm, offset_s, rate=100.0, jitter_ms=1.5, seed=0):
    rng = np.random.default_rng(seed)
    dev_us = np.arange(n, dtype=np.int64) * int(1e6 / rate)
    true = offset_s + dev_us * 1e-6 / (1 + drift_ppm * 1e-6)  # device runs fast: +
    late = rng.exponential(jitter_ms * 1e-3, n)
    late[rng.uniform(size=n) < 0.01] += rng.uniform(
        0.02, 0.2, int(np.sum(rng.uniform(size=n) < 0.01)) or 1
    )[0]
    host = np.round((true + late) * 1e9).astype(np.int64)
    s = Stream(
        name="imu",
        host_ns=host,
        counter=np.arange(n),
        fields={"device_time_us": dev_us},
    )
    return s, np.round(true * 1e9).astype(np.int64)


@pytest.mark.parametrize("drift_ppm", [-80.0, 0.0, 35.0])
def test_clock_recovers_drift_and_offset_despite_jitter(drift_ppm):
    s, true = _clock_stream(30_000, drift_ppm=drift_ppm, offset_s=1234.5)
    model = fit_clock(s)
    assert model.source == "device_time_us" and model.n_resets == 0
    assert model.drift_ppm == pytest.approx(drift_ppm, abs=1.0)
    t, ok = model.times(s)
    err = (t - true)[ok] / 1e6
    # every sample lands at its true time plus the mean delivery delay
    # (exponential, 1.5 ms), whatever its own delay; stalls do not move it
    assert np.abs(err - 1.5).max() < 0.15
    assert ok.mean() > 0.98
    q05 = fit_clock(s, quantile=0.05).times(s)[0]
    assert np.abs((q05 - true)[ok] / 1e6 - 1.5 * -np.log(0.95)).max() < 0.15
    # the receipt times themselves are off by the jitter, up to 200 ms
    assert np.abs(s.host_ns - true).max() / 1e6 > 20


@pytest.mark.parametrize("seed", range(12))
def test_a_polled_clock_keeps_its_rate_while_the_load_comes_and_goes(seed):
    """The camera's frames as a busy host receives them: any reply can be
    prompt, but from second to second half or nearly all of them are held
    back (by up to a frame period) as the machine's load comes and goes.
    How many are held moves any quantile of the delays (a 10 % quantile read
    up to 75 ppm of drift in these 12 takes); the prompt ones stay on the
    clock's line."""
    rng = np.random.default_rng(seed)
    n = 60 * 14  # 14 s at 60 Hz, the end-to-end recording's take
    true = 50.0 + np.arange(n) / 60.0
    busy = np.repeat(rng.uniform(0.5, 0.97, 14), 60)  # share held, per second
    late = rng.uniform(0.0, 0.3e-3, n)
    held = rng.uniform(size=n) < busy
    late[held] += rng.uniform(1e-3, 1 / 60, held.sum())
    s = Stream(
        name="polaris",
        host_ns=np.round((true + late) * 1e9).astype(np.int64),
        counter=np.arange(n),
    )
    model = fit_clock(s)
    assert abs(model.drift_ppm) < 10.0


def test_clock_splits_at_a_device_restart_and_at_a_lasting_jump():
    a, ta = _clock_stream(3000, drift_ppm=40, offset_s=100.0, seed=1)
    b, tb = _clock_stream(2000, drift_ppm=40, offset_s=135.0, seed=2)  # restarted at 0
    c, tc = _clock_stream(2000, drift_ppm=40, offset_s=160.0, seed=3)
    c = Stream(  # clock jumped forward by 1 h (e.g. re-synchronised), no restart
        name="imu",
        host_ns=c.host_ns,
        counter=c.counter + 5000,
        fields={"device_time_us": c["device_time_us"] + 3_600_000_000 + 20_000_000},
    )
    s = Stream.concatenate([a, b, c])
    model = fit_clock(s)
    assert model.n_resets == 2
    t, ok = model.times(s)
    err = (t - np.concatenate([ta, tb, tc]))[ok] / 1e6
    assert np.abs(err - 1.5).max() < 0.3
    # a single very late sample is not a restart
    one = Stream(
        name="imu", host_ns=a.host_ns.copy(), counter=a.counter, fields=a.fields
    )
    one.host_ns[1500] += 900_000_000
    m1 = fit_clock(one)
    assert m1.n_resets == 0 and m1.n_outliers >= 1
    _, ok1 = m1.times(one)
    assert not ok1[1500] and ok1.sum() >= len(one) - 40


def test_a_lasting_step_in_transport_delay_is_not_taken_for_drift():
    # frames held one scheduler tick (6 ms) longer from 70 % of the take on:
    # a transport change, not the clock running slow
    s, true = _clock_stream(2000, drift_ppm=150.0, offset_s=10.0, jitter_ms=0.2, seed=6)
    host = s.host_ns.copy()
    host[1400:] += 6_000_000
    stepped = Stream(name="imu", host_ns=host, counter=s.counter, fields=s.fields)
    model = fit_clock(stepped)
    assert model.n_resets == 0
    assert model.drift_ppm == pytest.approx(150.0, abs=5.0)
    t, _ = model.times(stepped)
    assert np.ptp(t - true) < 0.2e6  # one straight line through the true instants


def test_counter_clock_polaris_and_duplicates():
    rng = np.random.default_rng(4)
    frames = np.arange(5000) + 77
    frames = np.insert(frames, 100, frames[99])  # a polled frame seen twice
    true = 50.0 + (frames - 77) / 60.0 / (1 - 20e-6)  # camera 20 ppm slow
    host = np.round((true + rng.exponential(2e-3, len(frames))) * 1e9).astype(np.int64)
    s = Stream(name="polaris", host_ns=host, counter=frames)
    model = fit_clock(s)
    assert model.source == "counter" and model.n_duplicates == 1
    assert model.unit_ns == pytest.approx(1e9 / 60)
    assert model.drift_ppm == pytest.approx(-20, abs=1.5)
    t, ok = model.times(s)
    assert not ok[100] and ok.sum() == len(s) - 1
    assert np.abs((t - true * 1e9)[ok] - 2e6).max() < 0.3e6


def test_clock_errors_name_the_problem():
    with pytest.raises(AlignmentError, match="at least two"):
        fit_clock(Stream(name="imu", host_ns=[1], counter=[1]))
    with pytest.raises(ValueError, match="quantile=1.5"):
        fit_clock(Stream(name="imu", host_ns=[1, 2], counter=[1, 2]), quantile=1.5)
    legacy = Stream(
        name="imu", host_ns=[0, 10], counter=[1, 2], fields={"device_time_us": [-1, -1]}
    )
    with pytest.raises(AlignmentError, match="legacy"):
        fit_clock(legacy, source="device_time_us")
    assert fit_clock(legacy).source == "host"  # legacy: no clock, host-side counter
    assert fit_clock(legacy, source="host").times(legacy)[0].tolist() == [0, 10]


# -------------------------------------------------------------- resampling
def _turning(t_s: np.ndarray, hz: float = 0.5) -> np.ndarray:
    """A smooth rotation about a slowly wandering axis."""
    rv = np.c_[
        0.8 * np.sin(2 * np.pi * hz * t_s),
        0.5 * np.cos(2 * np.pi * 0.3 * t_s),
        0.3 * t_s,
    ]
    return Rotation.from_rotvec(rv).as_quat(scalar_first=True)


def test_slerp_resampling_equals_scipy_slerp_inside_segments():
    t = np.cumsum(np.r_[0, np.full(299, 10_000_000)]) + 123
    q = _turning(t / 1e9)
    q[::2] *= -1  # sign flips must not matter
    grid = make_grid(int(t[0]), int(t[-1]), 30.0)
    out, mask = resample_orientation(t, q, grid, period_ns=1e7)
    assert mask.all()
    ref = Slerp(t / 1e9, _rot(q))(grid / 1e9)
    assert ((ref.inv() * _rot(out)).magnitude() < 1e-9).all()
    assert (out[:, 0] >= 0).all()


@given(
    lost=st.lists(st.integers(0, 119), max_size=30),
    jitter=st.lists(st.floats(-0.3, 0.3), min_size=120, max_size=120),
    rate=st.sampled_from([30.0, 50.0, 100.0]),
)
def test_gaps_are_masked_never_interpolated(lost, jitter, rate):
    period = 1e9 / 60
    t = np.round(np.arange(120) * period + np.array(jitter) * period).astype(np.int64)
    t = np.sort(t)
    q = _turning(t / 1e9)
    valid = np.ones(120, bool)
    valid[lost] = False
    grid = make_grid(int(t[0]), int(t[-1]), rate)
    out, mask = resample_orientation(
        t, q, grid, period_ns=period, valid=valid, lowpass_hz=12.0
    )
    tv = t[valid]
    index_v = np.flatnonzero(valid)
    for g, m, o in zip(grid, mask, out, strict=True):
        i = np.searchsorted(tv, g, side="right") - 1
        on_sample = g in tv  # a grid point on a valid sample is that sample
        # between two valid samples that are neighbours (a lost sample between
        # them is a gap, however short the time) and close enough in time
        inside = on_sample or (
            0 <= i < len(tv) - 1
            and index_v[i + 1] - index_v[i] == 1
            and tv[i + 1] - tv[i] <= 1.5 * period
        )
        assert m == inside
        assert np.isfinite(o).all() == m
    # positions follow the same rule
    p, pm = resample_linear(
        t, np.c_[t / 1e6, -t / 1e6], grid, period_ns=period, valid=valid
    )
    np.testing.assert_array_equal(pm, mask)
    np.testing.assert_allclose(p[pm, 0], grid[pm] / 1e6)


def _gain(freq: float, lowpass_hz: float | None) -> float:
    """Measured gain of the resampler for a small y-rotation wobble at freq."""
    t = np.arange(0, 2000) * 10_000_000  # 100 Hz, 20 s
    ts = t / 1e9
    ang = 20 * np.sin(2 * np.pi * 0.3 * ts) + 2 * np.sin(2 * np.pi * freq * ts)
    q = Rotation.from_euler("y", ang[:, None], degrees=True).as_quat(scalar_first=True)
    grid = np.arange(int(t[100]), int(t[-100]), 1_000_000)  # dense, to see the wobble
    out, _ = resample_orientation(t, q, grid, period_ns=1e7, lowpass_hz=lowpass_hz)
    got = _rot(out).as_euler("YZX", degrees=True)[:, 0] - 20 * np.sin(
        2 * np.pi * 0.3 * grid / 1e9
    )
    ref = np.sin(2 * np.pi * freq * grid / 1e9)
    return float(np.dot(got, ref) / np.dot(ref, ref) / 2)


def test_lowpass_has_the_designed_gaussian_response():
    sigma = gaussian_sigma(12.0)
    for f in (1.0, 6.0, 12.0, 25.0):
        want = np.exp(-2 * (np.pi * sigma * f) ** 2)
        assert _gain(f, 12.0) == pytest.approx(want, abs=0.02), f
    assert _gain(12.0, 12.0) == pytest.approx(2**-0.5, abs=0.02)  # -3 dB at the cutoff
    # plain slerp keeps it, but for the linear-interpolation response sinc^2(f/fs)
    assert _gain(25.0, None) == pytest.approx(np.sinc(25.0 / 100.0) ** 2, abs=0.02)


def test_lowpass_is_unbiased_for_steady_motion_and_at_segment_ends():
    t = np.arange(0, 2000) * 10_000_000
    ts = t / 1e9
    grid = make_grid(int(t[100]), int(t[-100]), 30.0)
    lin = Rotation.from_euler("z", (ts * 40.0)[:, None], degrees=True).as_quat(
        scalar_first=True
    )
    valid = np.ones(len(t), bool)
    valid[1000:1010] = False
    lo, lm = resample_orientation(
        t, lin, grid, period_ns=1e7, valid=valid, lowpass_hz=12.0
    )
    assert (~lm).sum() == 3  # the 100 ms gap
    ang = np.degrees(_rot(lo[lm]).as_rotvec()[:, 2])
    err = (ang - grid[lm] / 1e9 * 40.0 + 180) % 360 - 180
    np.testing.assert_allclose(err, 0, atol=2e-5)  # single-precision window maths
    p, pm = resample_linear(
        t, np.c_[ts * 7.0], grid, period_ns=1e7, valid=valid, lowpass_hz=12.0
    )
    np.testing.assert_array_equal(pm, lm)
    np.testing.assert_allclose(p[pm, 0], grid[pm] / 1e9 * 7.0, atol=1e-9)


def test_hx711_counter_gap_is_a_gap_even_when_times_look_fine():
    t = np.arange(10) * 100_000_000
    counter = np.array(
        [0, 1, 2, 3, 5, 6, 7, 8, 9, 10]
    )  # sample 4 lost, times re-spaced
    v = np.arange(10.0)
    grid = np.array([250_000_000, 350_000_000, 650_000_000])
    out, mask = resample_linear(t, v, grid, period_ns=1e8, counter=counter)
    assert mask.tolist() == [True, False, True]
    np.testing.assert_allclose(out[[0, 2]], [2.5, 6.5])
    with pytest.raises(AlignmentError, match="must not decrease"):
        resample_linear(t[::-1], v, grid, period_ns=1e8)


@pytest.mark.parametrize("max_gap", [1.5, 2.5, 4.0])
def test_a_missing_sample_is_a_gap_for_positions_as_for_orientations(max_gap):
    period = 10_000_000
    t = np.arange(12) * period
    values = np.c_[t / 1e6, -t / 1e6]
    values[4] = np.nan  # one lost position
    valid = np.ones(12, bool)
    valid[8] = False  # and one flagged invalid
    grid = t[:-1] + period // 2
    p, pm = resample_linear(
        t, values, grid, period_ns=period, valid=valid, max_gap=max_gap
    )
    q = _turning(t / 1e9)
    q[4] = np.nan
    _, qm = resample_orientation(
        t, q, grid, period_ns=period, valid=valid, max_gap=max_gap
    )
    np.testing.assert_array_equal(pm, qm)
    # never across samples 4 and 8, whatever max_gap allows in time
    assert pm.tolist() == [i not in (3, 4, 7, 8) for i in range(11)]
    np.testing.assert_allclose(p[pm, 0], grid[pm] / 1e6)
    # a sample missing from the data altogether is still measured in time
    keep = np.r_[0:4, 5:12]
    _, tm = resample_linear(
        t[keep], values[keep] * 0, grid, period_ns=period, max_gap=max_gap
    )
    assert tm[3] == tm[4] == (max_gap >= 2)


# -------------------------------------------------------------------- lag
def _wrist_motion(t_s: np.ndarray, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    f = rng.uniform(0.2, 2.5, 6)
    ph = rng.uniform(0, 6.3, (6, 3))
    amp = rng.uniform(0.05, 0.3, (6, 3))
    rv = sum(amp[k] * np.sin(2 * np.pi * f[k] * t_s[:, None] + ph[k]) for k in range(6))
    return Rotation.from_rotvec(rv).as_quat(scalar_first=True)


@pytest.mark.parametrize("lag_ms", [-37.0, 0.0, 8.4])
def test_lag_is_found_from_angular_speed_with_noise_and_occlusions(lag_ms):
    rng = np.random.default_rng(5)
    tg = np.arange(0, 90, 0.01)
    tt = np.arange(0, 90, 1 / 60)
    mount = Rotation.from_euler("xyz", [20, -70, 110], degrees=True)
    cam = Rotation.from_euler("xyz", [5, 170, -30], degrees=True)
    hand = _rot(_wrist_motion(tg)) * Rotation.from_rotvec(
        rng.normal(0, np.radians(0.8), (len(tg), 3))
    )
    wrist = (
        cam
        * _rot(_wrist_motion(tt))
        * mount
        * Rotation.from_rotvec(rng.normal(0, np.radians(0.1), (len(tt), 3)))
    )
    valid = np.ones(len(tt), bool)
    for s in rng.integers(0, len(tt) - 200, 15):
        valid[s : s + rng.integers(5, 120)] = False
    wq = wrist.as_quat(scalar_first=True)
    wq[~valid] = np.nan
    rep = estimate_lag(
        (tg * 1e9).astype(np.int64),
        hand.as_quat(scalar_first=True),
        ((tt + lag_ms / 1e3) * 1e9).astype(np.int64),
        wq,
        glove_period_ns=1e7,
        tracker_period_ns=1e9 / 60,
    )
    assert rep.confident, str(rep)
    assert abs(rep.lag_s * 1e3 - lag_ms) < 1.0, str(rep)
    assert rep.stderr_s < 1e-3 and rep.correlation > 0.8
    assert "tracker lags glove by" in str(rep)


def test_lag_without_motion_is_not_confident():
    rng = np.random.default_rng(6)
    t = np.arange(0, 30, 0.01)
    still = Rotation.from_rotvec(rng.normal(0, np.radians(0.3), (len(t), 3))).as_quat(
        scalar_first=True
    )
    other = Rotation.from_rotvec(rng.normal(0, np.radians(0.3), (len(t), 3))).as_quat(
        scalar_first=True
    )
    rep = estimate_lag(
        (t * 1e9).astype(np.int64),
        still,
        (t * 1e9).astype(np.int64),
        other,
        glove_period_ns=1e7,
        tracker_period_ns=1e7,
    )
    assert not rep.confident and rep.reasons
    nan = np.full_like(other, np.nan)
    with pytest.raises(AlignmentError, match="share only"):
        estimate_lag(
            (t * 1e9).astype(np.int64),
            still,
            (t * 1e9).astype(np.int64),
            nan,
            glove_period_ns=1e7,
            tracker_period_ns=1e7,
        )


def test_lag_search_decimates_only_signals_low_passed_well_below_the_grid():
    # unfiltered angular velocities (lowpass_hz=None) with content up to the
    # grid's Nyquist rate: every grid point counts
    from scipy.ndimage import gaussian_filter1d

    from handtool.alignment._lag import lag_from_grid

    rng = np.random.default_rng(1)
    n, rate, shift = 900, 30.0, 4
    slow = gaussian_filter1d(rng.normal(0, 1, (n + shift, 3)), 5, axis=0) * 6
    fast = ((-1.0) ** np.arange(n + shift))[:, None] * np.array([1.0, -0.5, 0.8])
    x = slow + fast
    glove = x[shift:]
    tracker = x[:-shift] + rng.normal(0, 0.3, (n, 3))  # later by `shift` steps
    rep = lag_from_grid(glove, tracker, rate, lowpass_hz=None)
    assert rep.confident, str(rep)
    assert abs(rep.lag_s * rate - shift) < 0.1, str(rep)


# ------------------------------------------------------- whole sessions
@dataclass
class Truth:
    latency_glove_s: float  # motion instant -> glove time tag after clock fit
    lag_s: float
    hand: object
    rel: object  # callable: true time -> R_W^-1 R_T
    jaw: object


def synth_session(duration=60.0, *, lag_s=0.023, seed=0, occlusions=True):
    """Glove board (IMU 100 Hz + HX711 10 Hz) and Polaris (60 Hz), own clocks."""
    rng = np.random.default_rng(seed)
    fusion_delay, imu_latency, pol_latency = 0.012, 0.004, 0.039
    t0_host = 5000.0

    def angles(ts):
        a = np.zeros((len(ts), 15))
        a[:, 13] = 25 * np.sin(2 * np.pi * 0.6 * ts)  # wrist flexion
        a[:, 14] = 10 * np.sin(2 * np.pi * 0.37 * ts + 1)
        a[:, 2] = 30 + 20 * np.sin(2 * np.pi * 0.9 * ts)
        return a

    def forearm(ts):
        return Rotation.from_rotvec(
            np.c_[
                0.3 * np.sin(0.5 * ts),
                0.2 * np.sin(0.8 * ts + 2),
                0.4 * np.sin(0.3 * ts),
            ]
        )

    def hand_rot(ts):
        return MODEL.segment_rotations(angles(ts), forearm(ts))[1]

    cam = Rotation.from_euler("xyz", [180, 10, 30], degrees=True)
    mount = Rotation.from_euler("xyz", [0, -90, 15], degrees=True)

    def wrist_rot(ts):
        return cam * hand_rot(ts) * mount

    def rel_rot(ts):
        return Rotation.from_euler(
            "ZYX",
            np.c_[
                20 * np.sin(1.1 * ts), 15 * np.sin(0.7 * ts + 1), 10 * np.cos(0.5 * ts)
            ],
            degrees=True,
        )

    def jaw(ts):
        return 15 + 15 * np.sin(2 * np.pi * 0.4 * ts)

    # board clock: 100 Hz, drift +42 ppm
    n = int(duration * 100)
    dev_us = np.arange(n, dtype=np.int64) * 10_000 + 777
    true_i = t0_host + 0.3 + (dev_us - 777) * 1e-6 * (1 + 42e-6)
    q = MODEL.segment_quaternions(
        angles(true_i - fusion_delay), forearm(true_i - fusion_delay)
    )
    q = (
        (
            _rot(q.reshape(-1, 4))
            * Rotation.from_rotvec(rng.normal(0, np.radians(0.5), (n * 12, 3)))
        )
        .as_quat(scalar_first=True)
        .reshape(n, 12, 4)
    )
    recv = true_i + imu_latency + rng.exponential(1.2e-3, n)
    imu = Stream(
        name="imu",
        host_ns=np.round(recv * 1e9).astype(np.int64),
        counter=np.arange(n) + 10,
        fields={
            "quaternion": q,
            "valid": np.ones((n, 12), bool),
            "device_time_us": dev_us,
        },
    )
    # HX711 at 10 Hz on its own oscillator (-0.3 %), carried by the next board frame
    m = int(duration * 10) - 2
    hx_true = t0_host + 0.35 + np.arange(m) * 0.1 * (1 - 3e-3)
    hx_dev_us = 777 + np.round((hx_true - t0_host - 0.3) / (1 + 42e-6) * 1e6).astype(
        np.int64
    )
    carrier = np.searchsorted(true_i, hx_true)
    # a conversion averages the gauge over its period: the value is the
    # jaw half a period before the board reads it
    counts = 12_000 + 3_000 * jaw(hx_true - 0.05) + rng.normal(0, 20, m)
    hx = Stream(
        name="hx711",
        host_ns=imu.host_ns[carrier],
        counter=np.arange(m) + 3,
        fields={
            "counts": np.round(counts).astype(np.int32),
            "device_time_us": hx_dev_us,
        },
    )
    # Polaris: 60 Hz frame counter, drift -15 ppm
    k = int(duration * 60)
    frames = np.arange(k) + 4000
    true_j = t0_host + 0.1 + (frames - 4000) / 60.0 * (1 - 15e-6)
    ts = true_j
    w = wrist_rot(ts) * Rotation.from_rotvec(rng.normal(0, np.radians(0.05), (k, 3)))
    tool = (
        wrist_rot(ts)
        * rel_rot(ts)
        * Rotation.from_rotvec(rng.normal(0, np.radians(0.05), (k, 3)))
    )
    fields = {}
    for name, r in (("wrist", w), ("tool", tool)):
        quat = r.as_quat(scalar_first=True)
        trans = np.c_[100 * np.sin(ts), 50 * np.cos(ts), -1500 + 0 * ts] + rng.normal(
            0, 0.25, (k, 3)
        )
        if occlusions and name == "tool":
            for s0 in (600, 1500, 2400):
                quat[s0 : s0 + 30] = np.nan
                trans[s0 : s0 + 30] = np.nan
        fields[f"{name}/quaternion"] = quat
        fields[f"{name}/translation"] = trans
    recv_p = true_j + pol_latency + rng.exponential(2e-3, k)
    pol = Stream(
        name="polaris",
        host_ns=np.round(recv_p * 1e9).astype(np.int64),
        counter=frames,
        fields=fields,
    )
    # glove tags motion s at s + fusion + imu_latency; tracker at s + pol_latency
    truth = Truth(
        latency_glove_s=fusion_delay + imu_latency,
        lag_s=pol_latency - fusion_delay - imu_latency,
        hand=hand_rot,
        rel=rel_rot,
        jaw=jaw,
    )
    return {"imu": imu, "hx711": hx, "polaris": pol}, truth


@pytest.fixture(scope="module")
def aligned():
    streams, truth = synth_session()
    return align_session(streams, name="synthetic"), truth, streams


def test_session_lag_and_clock_are_recovered(aligned):
    al, truth, _ = aligned
    assert al.lag is not None and al.lag.confident, al.report()
    assert abs(al.lag.lag_s - truth.lag_s) < 1e-3, al.report()
    assert al.lag_applied_s == al.lag.lag_s
    # the synthetic board clock runs 42 ppm slow, the camera's 15 ppm fast
    assert al.clocks["imu"].drift_ppm == pytest.approx(
        -42, abs=3
    )  # 60 s of 1 ms jitter
    assert al.clocks["polaris"].drift_ppm == pytest.approx(15, abs=5)
    assert al.clocks["hx711"] is al.clocks["imu"]  # same board clock
    assert al.rate == 30.0
    np.testing.assert_allclose(np.diff(al.t_ns), 1e9 / 30, atol=1)
    assert "lag applied" in al.report()


def test_session_targets_match_truth_and_occlusions_are_masked(aligned):
    al, truth, _ = aligned
    s = (al.t_ns / 1e9) - truth.latency_glove_s  # the motion instant of each grid point
    w, t = al.tools["wrist"], al.tools["tool"]
    ok = w["mask"] & t["mask"]
    rel = _rot(w["quaternion"][ok]).inv() * _rot(t["quaternion"][ok])
    err = np.degrees((truth.rel(s[ok]).inv() * rel).magnitude())
    assert np.sqrt(np.mean(err**2)) < 0.12 and err.max() < 0.5
    # the three occlusions (30 frames = 0.5 s each) are masked rows, about 15 each
    assert 3 * 13 <= (~t["mask"]).sum() <= 3 * 17 + 2
    assert np.isnan(t["quaternion"][~t["mask"]]).all()
    assert (~w["mask"]).sum() <= 1  # the last row, past the shifted tracker
    # the glove's hand sensor agrees with the truth too (0.5 deg noise, low-passed)
    hand = _rot(al.imu_quaternion[:, 1])
    herr = np.degrees((truth.hand(s).inv() * hand).magnitude())
    assert np.median(herr) < 0.6
    # the HX711 (10 Hz) interpolated to the grid follows the jaw
    jaw = (al.hx711_counts - 12_000) / 3_000
    m = al.hx711_mask
    assert m.mean() > 0.95
    assert np.abs(jaw[m] - truth.jaw(s[m])).max() < 1.0


def test_session_without_a_wrist_marker_or_streams_is_an_error():
    streams, _ = synth_session(5.0)
    with pytest.raises(AlignmentError, match="wrist_tool='forearm'"):
        align_session(streams, wrist_tool="forearm")
    with pytest.raises(AlignmentError, match="no 'polaris' stream"):
        align_session({"imu": streams["imu"]})
    with pytest.raises(TypeError, match="not a Stream"):
        align_session({"imu": 1, "polaris": 2})


def test_a_mostly_hidden_wrist_marker_skips_the_lag_instead_of_failing():
    streams, _ = synth_session(8.0, occlusions=False)
    pol = streams["polaris"]
    fields = dict(pol.fields)
    for key in ("wrist/quaternion", "wrist/translation"):
        hidden = np.array(fields[key], dtype=np.float64)
        hidden[40:] = np.nan  # seen for the first 0.7 s only
        fields[key] = hidden
    streams["polaris"] = pol.with_fields(fields)
    with pytest.warns(DataWarning, match="session hidden: the glove-tracker lag"):
        al = align_session(streams, name="hidden")
    assert al.lag is not None and not al.lag.confident
    assert al.lag_applied_s == 0.0 and np.isnan(al.lag.lag_s)
    assert "share only" in al.lag.reasons[0], al.lag.reasons
    assert "NOT confident: no estimate" in al.report()
    assert al.tools["tool"]["mask"].mean() > 0.9  # the rest is aligned as usual
