"""Alignment against the simulator's ground truth (handtool.datasets).

Clock models, lag, resampled targets and the Dataset built from simulated
device streams, checked against the truth the simulator knows: true sample
instants, clock offsets and drifts, the glove-to-tracker lag, noise-free
targets, occlusions.
"""

from __future__ import annotations

import numpy as np
import pytest

from handtool.alignment import align_session, build_dataset, fit_clock, to_dataset
from handtool.calibration import StaticPose, fit_jaw_calibration
from handtool.dataset import Dataset
from handtool.datasets import simulate_session
from handtool.exceptions import CalibrationError
from handtool.preprocessing import JointAngles
from handtool.recording import write_session
from handtool.rotations import angle_difference

ANGLES = [0.0, 10.0, 20.0, 30.0]


def _jaw(session):
    """The jaw calibration a user would fit: counts at 0/10/20/30 deg."""
    gauge = session.truth.jaw_gauge
    rng = np.random.default_rng(0)
    counts = np.concatenate(
        [gauge.counts(a) + rng.normal(0, gauge.noise_counts, 40) for a in ANGLES]
    )
    return fit_jaw_calibration(counts, np.repeat(ANGLES, 40))


@pytest.fixture(scope="module")
def sim():
    # a well-calibrated glove (0.3 deg), so 60 s pin the lag well below 1 ms
    return simulate_session(duration_s=60.0, random_state=3, imu_noise_deg=0.3)


@pytest.fixture(scope="module")
def aligned(sim):
    return align_session(sim)


def test_clock_models_put_samples_at_their_true_instants(sim, aligned):
    truth = sim.truth
    for stream, clock in (("imu", "board"), ("polaris", "polaris")):
        s = sim.streams[stream]
        model = aligned.clocks[stream]
        t, ok = model.times(s)
        c = truth.clocks[clock]
        # the true instant plus the stream's mean delivery latency
        want = truth.host_t0_ns + (truth.sample_times[stream] + c.latency_s) * 1e9
        err_ms = (t - want)[ok] / 1e6
        assert np.abs(err_ms).max() < 0.5, stream
        assert ok.mean() > 0.999
        assert model.drift_ppm == pytest.approx(c.drift_ppm, abs=3.0), stream
        # the device clock's offset: its reading at the session start (t = 0)
        # is where the model puts the samples received at host_t0 + latency
        at_t0 = model.device_time_at(truth.host_t0_ns + round(c.latency_s * 1e9)) / 1e9
        assert at_t0 == pytest.approx(c.offset_s, abs=1e-3), stream
    # the receipt times alone are off by the transport's jitter
    pol = sim.streams["polaris"]
    raw = (pol.host_ns - truth.host_t0_ns) / 1e9 - truth.sample_times["polaris"] - 0.020
    assert np.abs(raw).max() > 2e-3


def test_hx711_is_timed_by_the_board_clock_at_its_conversion_midpoint(sim, aligned):
    # the HX711 has its own oscillator (drift of a few thousand ppm) and rides
    # in the board's frames; the alignment times it with the board clock
    hx, truth = sim.streams["hx711"], sim.truth
    assert aligned.clocks["hx711"] is aligned.clocks["imu"]
    assert "centred" in aligned.meta["hx711"]
    _jaw(sim).apply(aligned.hx711_counts)
    m = aligned.hx711_mask
    assert m.mean() > 0.99
    naive = fit_clock(hx)  # its own counter: the oscillator's rate, not the board's
    assert abs(naive.drift_ppm - truth.clocks["hx711"].drift_ppm) < 500


def test_lag_is_recovered_within_a_millisecond(sim, aligned):
    rep = aligned.lag
    assert rep.confident, str(rep)
    assert rep.glove_sensor == "forearm"  # the wrist marker rides on the forearm
    assert abs(rep.lag_s - sim.truth.lag_s) < 1e-3, (rep.lag_s, sim.truth.lag_s)
    assert rep.stderr_s < 0.5e-3
    assert aligned.lag_applied_s == rep.lag_s


def test_dataset_targets_match_the_truth_within_noise(sim):
    ds = build_dataset(sim, jaw_calibration=_jaw(sim), names=["s3"])
    assert isinstance(ds, Dataset) and ds.session_names == ("s3",)
    assert ds.X.shape[1] == 48 and ds.target_names == ("roll", "pitch", "yaw", "jaw")
    err = angle_difference(ds.y, ds.y_true)
    rmse = np.sqrt(np.mean(err**2, axis=0))
    # Polaris noise is 0.1 deg per marker; the jaw gauge's tens of counts
    assert (rmse[:3] < 0.12).all(), rmse
    assert rmse[3] < 0.05, rmse
    assert np.abs(err[:, :3]).max() < 0.8
    # rows dropped are counted, by reason
    assert ds.meta["n_dropped"] == ds.meta["n_grid"] - len(ds)
    assert ds.meta["dropped"]["truth"] > 0  # static pose and pick-up: no tool in hand
    assert ds.meta["lag_confident"] is True
    assert np.diff(ds.t).min() == pytest.approx(1 / 30, abs=1e-6)


def test_occlusions_are_dropped_rows_never_interpolated(sim):
    ds = build_dataset(sim, jaw_calibration=_jaw(sim), lowpass_hz=None)
    pol = sim.streams["polaris"]
    missing = ~np.isfinite(pol["tool/quaternion"]).all(axis=1)
    assert missing.sum() > 30  # the session has occlusions
    # every row lies between two consecutive visible tool frames (model time)
    al = align_session(sim, lowpass_hz=None)
    t, _ = al.clocks["polaris"].times(pol)
    t = t - round(al.lag_applied_s * 1e9)
    rows = ds.meta["rows"]["host_ns"]
    i = np.searchsorted(t, rows, side="right") - 1
    on_frame = t[np.clip(i, 0, len(t) - 1)] == rows
    both_visible = ~missing[i] & (on_frame | ~missing[np.minimum(i + 1, len(t) - 1)])
    assert both_visible.all()
    assert (
        np.diff(pol.counter)[i[~on_frame]] == 1
    ).all()  # no frame skipped in between
    assert ds.meta["dropped"]["tool"] > 0


def test_angles_representation_is_joint_angles_of_the_quaternions(sim):
    jaw = _jaw(sim)
    q = build_dataset(sim, jaw_calibration=jaw, static_pose=sim.truth.static_pose)
    a = build_dataset(
        sim,
        jaw_calibration=jaw,
        representation="angles",
        static_pose=sim.truth.static_pose,
    )
    assert a.feature_names == sim.hand_model.joint_names
    ja = JointAngles(static_pose=sim.truth.static_pose).fit(q.X)
    np.testing.assert_allclose(a.X, ja.transform(q.X), atol=1e-9)
    np.testing.assert_array_equal(a.y, q.y)
    # with the static pose the joints follow the truth to about a degree
    truth = sim.truth.evaluate(
        (q.meta["rows"]["host_ns"] - sim.truth.host_t0_ns) / 1e9 - 0.003
    )
    err = angle_difference(a.X, truth["joint_angles"])
    assert np.median(np.abs(err)) < 1.0


def test_a_static_pose_is_matched_to_the_hand_model_by_sensor_name(sim, aligned):
    names = list(sim.hand_model.sensor_names)
    ref = np.asarray(sim.truth.static_pose).reshape(len(names), 4)
    in_order = StaticPose(quaternions=ref, sensor_names=names)
    # captured with the sensors in another order: same pose, other layout
    shuffled = StaticPose(quaternions=ref[::-1], sensor_names=names[::-1])
    jaw = _jaw(sim)
    kw = {"jaw_calibration": jaw, "representation": "angles"}
    want = to_dataset(aligned, static_pose=sim.truth.static_pose, **kw)
    for pose in (in_order, shuffled, shuffled.to_dict()):
        got = to_dataset(aligned, static_pose=pose, **kw)
        np.testing.assert_allclose(got.X, want.X, atol=1e-12)
        q = to_dataset(aligned, jaw_calibration=jaw, static_pose=pose)
        np.testing.assert_allclose(
            q.meta["static_poses"][aligned.name], sim.truth.static_pose
        )


def test_several_sessions_combine_and_round_trip(tmp_path, sim):
    other = simulate_session(duration_s=30.0, random_state=4, imu_noise_deg=0.3)
    ds = build_dataset(
        [sim, other], jaw_calibration=[_jaw(sim), _jaw(other)], names=["a", "b"]
    )
    assert ds.session_names == ("a", "b") and ds.n_sessions == 2
    n_a = int((ds.groups == 0).sum())
    assert 0 < n_a < len(ds) and (ds.groups[n_a:] == 1).all()
    assert ds.meta["n_dropped"] == sum(p["n_dropped"] for p in ds.meta["parts"])
    back = Dataset.load(ds.save(tmp_path / "ds"))
    np.testing.assert_array_equal(back.X, ds.X)
    assert back.meta["parts"][1]["lag_confident"] in (True, False)
    assert ds.to_csv(tmp_path / "ds.csv").read_text().count("\n") == len(ds) + 1


def test_each_session_gets_its_own_static_pose(sim):
    other = simulate_session(duration_s=30.0, random_state=4, imu_noise_deg=0.3)
    sessions, jaws = [sim, other], [_jaw(sim), _jaw(other)]
    poses = [sim.truth.static_pose, other.truth.static_pose]
    both = build_dataset(
        sessions, jaw_calibration=jaws, representation="angles", static_pose=poses
    )
    assert both.n_sessions == 2  # unnamed sessions stay apart
    for i, s in enumerate(sessions):
        alone = build_dataset(
            s, jaw_calibration=jaws[i], representation="angles", static_pose=poses[i]
        )
        np.testing.assert_allclose(both.X[both.groups == i], alone.X)
    with pytest.raises(ValueError, match="1 entries for 2 sessions"):
        build_dataset(sessions, jaw_calibration=jaws, static_pose=poses[:1])


def test_recorded_session_file_gives_the_same_dataset(tmp_path):
    sim = simulate_session(duration_s=20.0, random_state=5, imu_noise_deg=0.3)
    path = tmp_path / "s.mcap"
    jaw = _jaw(sim)
    write_session(
        path, sim.streams, foxglove=False, fsync=False, calibrations={"jaw": jaw}
    )
    from_sim = build_dataset(sim, jaw_calibration=jaw, lag=0.017)
    from_file = build_dataset(path, lag=0.017)  # the jaw calibration recorded with it
    assert from_file.session_names == ("s",)
    np.testing.assert_array_equal(from_file.X, from_sim.X)
    np.testing.assert_array_equal(from_file.y, from_sim.y)
    assert from_file.y_true is None  # a recording has no ground truth
    with pytest.raises(CalibrationError, match="no jaw calibration"):
        build_dataset({"imu": sim.streams["imu"], "polaris": sim.streams["polaris"]})


def test_a_jaw_calibration_of_another_instrument_warns_of_a_constant_jaw(sim, aligned):
    """Counts far outside its range: every row clips to one end (30 deg)."""
    import warnings

    from handtool.exceptions import DataWarning

    other = fit_jaw_calibration(
        np.repeat([7e6, 7.1e6, 7.2e6, 7.3e6], 5), np.repeat(ANGLES, 5)
    )
    with pytest.warns(DataWarning, match=r"jaw is (0|30)\.00 on every row of session"):
        ds = to_dataset(aligned, jaw_calibration=other)
    assert np.ptp(ds.y[:, 3]) == 0
    with warnings.catch_warnings():
        warnings.simplefilter("error", DataWarning)  # the right one: no warning
        to_dataset(aligned, jaw_calibration=_jaw(sim))
