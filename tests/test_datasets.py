"""The synthetic surgeon: physics, device streams, determinism, the Dataset."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handtool.datasets import (
    TARGET_NAMES,
    TASKS,
    TOOL_EULER_SEQ,
    Dataset,
    JawGauge,
    Surgeon,
    make_hand_tool_dataset,
    simulate_session,
)
from handtool.hand import default_hand_model
from handtool.rotations import angle_difference, geodesic_angle


def _rot(q):
    return Rotation.from_quat(np.asarray(q), scalar_first=True)


@pytest.fixture(scope="module")
def session():
    return simulate_session(duration_s=20.0, random_state=7)


# ---------------------------------------------------------------- kinematics
def test_joint_angles_recovered_from_truth_segments(session):
    truth = session.truth
    model = session.hand_model
    rots = [_rot(truth.segment_quaternions[:, i]) for i in range(model.n_sensors)]
    recovered = model.joint_angles(rots)
    assert np.abs(angle_difference(recovered, truth.joint_angles)).max() < 1e-6


def test_joints_stay_in_physiological_ranges(session):
    lo, hi = session.hand_model.joint_ranges.T
    a = session.truth.joint_angles
    assert np.all(a > lo) and np.all(a < hi)
    # and they move: the fingers are not frozen
    assert np.all(a[session.truth.held].std(axis=0) > 0.5)


def test_static_pose_is_all_zero_then_moves(session):
    truth = session.truth
    static = truth.t < truth.static_pose_s
    assert static.any()
    assert np.all(truth.joint_angles[static] == 0.0)
    assert not truth.held[static].any()
    assert np.all(truth.jaw[static] == 0.0)
    assert np.isnan(truth.tool_angles[static]).all()


def test_tool_relative_pose_is_inverse_wrist_times_tool(session):
    truth = session.truth
    held = truth.held
    wrist = _rot(truth.wrist_quaternion[held])
    tool = _rot(truth.tool_quaternion[held])
    rel = wrist.inv() * tool
    assert np.max(geodesic_angle(rel, _rot(truth.relative_quaternion[held]))) < 1e-6
    p_rel = wrist.inv().apply(
        truth.tool_translation[held] - truth.wrist_translation[held]
    )
    assert np.abs(p_rel - truth.relative_translation[held]).max() < 1e-6
    angles = rel.as_euler(TOOL_EULER_SEQ, degrees=True)
    assert np.abs(angle_difference(angles, truth.tool_angles[held])).max() < 1e-6


def test_jaw_within_0_30_and_used(session):
    jaw = session.truth.jaw
    assert jaw.min() >= 0.0 and jaw.max() <= 30.0
    held = session.truth.held
    assert (jaw[held] < 1.0).mean() > 0.1  # often clamped
    assert jaw[held].max() > 20.0  # and opened wide


def test_truth_evaluate_matches_grid(session):
    truth = session.truth
    idx = np.array([50, 700, 1999])
    at = truth.evaluate(truth.t[idx])
    assert np.allclose(at["joint_angles"], truth.joint_angles[idx])
    assert np.allclose(at["targets"], truth.targets[idx], equal_nan=True)


# ------------------------------------------------------------ IMU stream
def test_imu_stream_follows_the_contract(session):
    imu = session.streams["imu"]
    n = len(imu)
    assert (
        imu["quaternion"].shape == (n, 12, 4) and imu["quaternion"].dtype == np.float64
    )
    assert (
        imu["calibration"].shape == (n, 12, 4) and imu["calibration"].dtype == np.uint8
    )
    assert imu["valid"].shape == (n, 12) and imu["valid"].dtype == bool
    assert imu["device_time_us"].dtype == np.int64
    assert np.all(np.diff(imu.counter) == 1)
    assert np.all(np.diff(imu.host_ns) >= 0)
    assert imu["calibration"].max() <= 3
    assert n == pytest.approx(20.0 * 100.0, abs=2)


def test_imu_quaternions_are_q14_and_not_renormalised(session):
    q = session.streams["imu"]["quaternion"]
    ok = np.isfinite(q).all(axis=2)
    raw = q[ok] * 2**14
    assert np.array_equal(raw, np.round(raw))
    norms = np.linalg.norm(q[ok], axis=1)
    assert np.abs(norms - 1.0).max() < 2e-4
    assert np.any(norms != 1.0)
    assert np.all(q[ok][:, 0] >= 0)


def test_imu_dropouts_are_nan_and_flagged():
    s = simulate_session(
        duration_s=10.0, random_state=3, imu_dropout_per_min=30.0, static_pose_s=0.0
    )
    imu = s.streams["imu"]
    invalid = ~imu["valid"]
    assert invalid.any()
    assert np.isnan(imu["quaternion"][invalid]).all()
    assert np.isfinite(imu["quaternion"][~invalid]).all()
    assert np.all(imu["calibration"][invalid] == 0)


def test_joint_angles_transformer_recovers_joints_from_the_imu_stream(session):
    from handtool.preprocessing import JointAngles

    imu = session.streams["imu"]
    truth = session.truth
    ok = imu["valid"].all(axis=1)
    X = imu["quaternion"][ok].reshape(-1, 48)
    est = JointAngles(static_pose=truth.static_pose).fit(X).transform(X)
    true = truth.evaluate(truth.sample_times["imu"][ok])["joint_angles"]
    err = angle_difference(est, true)
    # sensor errors of about a degree, most of it shared and cancelling
    assert np.sqrt(np.mean(err**2)) < 1.0
    assert np.abs(err).max() < 6.0
    # without the static pose the mounting offsets show
    raw = JointAngles().fit(X).transform(X)
    assert np.sqrt(np.mean(angle_difference(raw, true) ** 2)) > 3.0


def test_imu_mode_headings_need_the_heading_calibration():
    from handtool.preprocessing import JointAngles

    s = simulate_session(
        duration_s=8.0, random_state=5, imu_mode="imu", mounting_deg=0.0
    )
    imu, truth = s.streams["imu"], s.truth
    assert np.all(imu["calibration"][:, :, 3] == 0)  # no magnetometer
    assert np.ptp(truth.imu_heading_deg) > 30.0
    ok = imu["valid"].all(axis=1)
    X = imu["quaternion"][ok].reshape(-1, 48)
    true = truth.evaluate(truth.sample_times["imu"][ok])["joint_angles"]
    heading = (
        JointAngles(static_pose=truth.static_pose, offset="heading").fit(X).transform(X)
    )
    mounting = (
        JointAngles(static_pose=truth.static_pose, offset="mounting")
        .fit(X)
        .transform(X)
    )
    rms = [
        np.sqrt(np.mean(angle_difference(e, true) ** 2)) for e in (heading, mounting)
    ]
    assert rms[0] < 1.0 < 3.0 < rms[1]


# ----------------------------------------------------------------- clocks
def test_clocks_drift_as_configured():
    s = simulate_session(
        duration_s=30.0,
        random_state=11,
        clock_drift_ppm={"board": 80.0, "polaris": -40.0, "hx711": 1500.0},
        clock_offset_s={"board": 12.5},
        latency_s={"board": 0.002, "polaris": 0.025},
        jitter_s={"board": 0.0005, "polaris": 0.001},
    )
    truth = s.truth
    t_imu = truth.sample_times["imu"]
    dev = s.streams["imu"]["device_time_us"] / 1e6
    slope, icpt = np.polyfit(t_imu, dev, 1)
    assert (slope - 1.0) * 1e6 == pytest.approx(80.0, abs=0.5)
    assert icpt == pytest.approx(12.5, abs=1e-5)
    t_pol = truth.sample_times["polaris"]
    slope = np.polyfit(t_pol, s.streams["polaris"].counter / 60.0, 1)[0]
    assert (slope - 1.0) * 1e6 == pytest.approx(-40.0, abs=0.5)
    hx = s.streams["hx711"]
    assert np.all(np.diff(hx.counter) == 1)
    period = np.polyfit(np.arange(len(hx)), truth.sample_times["hx711"], 1)[0]
    assert period == pytest.approx(1.0 / (80.0 * (1.0 + 1500e-6)), rel=1e-6)
    # host receipt = true instant + latency + zero-mean jitter
    for name, stream, t in (
        ("board", s.streams["imu"], t_imu),
        ("polaris", s.streams["polaris"], t_pol),
    ):
        delay = (stream.host_ns - truth.host_t0_ns) / 1e9 - t
        clock = truth.clocks[name]
        assert np.mean(delay) == pytest.approx(clock.latency_s, abs=2e-4)
        assert np.std(delay) == pytest.approx(clock.jitter_s, rel=0.2)
        assert delay.min() >= 0.0
    assert truth.lag_s == pytest.approx(0.023)


def test_hx711_rides_on_the_board_clock_and_frames():
    s = simulate_session(duration_s=10.0, random_state=2, hx711_rate=10)
    hx, imu, truth = s.streams["hx711"], s.streams["imu"], s.truth
    assert len(hx) == pytest.approx(100, abs=2)
    assert hx["counts"].dtype == np.int32
    assert np.isin(hx.host_ns, imu.host_ns).all()
    # stamped when read: after the conversion that ends half a period after
    # the instant it stands for
    board = truth.clocks["board"]
    read_t = board.true_time(hx["device_time_us"] / 1e6)
    lag = read_t - truth.sample_times["hx711"]
    assert np.all(lag >= 0.05 - 1e-6) and np.all(lag <= 0.05 + 6e-4)


def test_hx711_counts_follow_the_true_gauge(session):
    hx, truth = session.streams["hx711"], session.truth
    gauge = truth.jaw_gauge
    jaw_true = truth.evaluate(truth.sample_times["hx711"])["jaw"]
    err = gauge.jaw(hx["counts"]) - jaw_true
    assert np.std(err) == pytest.approx(gauge.noise_counts / abs(gauge.gain), rel=0.25)
    assert np.abs(hx["counts"]).max() < 2**23


# ----------------------------------------------------------------- Polaris
def test_polaris_occlusions_are_nan_rows_never_zeros():
    s = simulate_session(duration_s=30.0, random_state=4, occlusion_per_min=(6.0, 12.0))
    pol = s.streams["polaris"]
    for tool in ("wrist", "tool"):
        q, p, e = (
            pol[f"{tool}/quaternion"],
            pol[f"{tool}/translation"],
            pol[f"{tool}/error"],
        )
        hidden = np.isnan(q).any(axis=1)
        assert hidden.any() and not hidden.all()
        assert (
            np.isnan(q[hidden]).all()
            and np.isnan(p[hidden]).all()
            and np.isnan(e[hidden]).all()
        )
        assert np.isfinite(q[~hidden]).all() and np.isfinite(p[~hidden]).all()
        assert not np.any(np.all(p[~hidden] == 0.0, axis=1))
        assert pol[f"{tool}/status"].dtype == np.uint32
        assert np.all(pol[f"{tool}/status"] & 0x31 == 0x31)
        # gaps come in runs, not scattered frames
        starts = np.flatnonzero(np.diff(hidden.astype(int)) == 1)
        assert hidden.sum() > 2 * len(starts)
    # the tool is out of view until it is picked up
    before = s.truth.sample_times["polaris"] < s.truth.hold_from_s
    assert np.isnan(pol["tool/quaternion"][before]).all()
    assert np.isfinite(pol["wrist/quaternion"][before]).any()


def test_polaris_noise_levels(session):
    pol, truth = session.streams["polaris"], session.truth
    at = truth.evaluate(truth.sample_times["polaris"])
    for tool in ("wrist", "tool"):
        ok = np.isfinite(pol[f"{tool}/quaternion"]).all(axis=1)
        dp = pol[f"{tool}/translation"][ok] - at[f"{tool}_translation"][ok]
        assert np.sqrt(np.mean(np.sum(dp**2, axis=1))) == pytest.approx(0.25, rel=0.15)
        da = geodesic_angle(
            _rot(pol[f"{tool}/quaternion"][ok]), _rot(at[f"{tool}_quaternion"][ok])
        )
        assert np.sqrt(np.mean(da**2)) == pytest.approx(0.1, rel=0.15)
        # NDI's camera frame: the volume lies along -z
        assert np.all(pol[f"{tool}/translation"][ok][:, 2] < -900.0)


# ------------------------------------------------------------ determinism
def _same_streams(a, b):
    for name in a.streams:
        sa, sb = a.streams[name], b.streams[name]
        if not (
            np.array_equal(sa.host_ns, sb.host_ns)
            and np.array_equal(sa.counter, sb.counter)
        ):
            return False
        for key in sa.fields:
            if not np.array_equal(
                sa[key], sb[key], equal_nan=sa[key].dtype.kind == "f"
            ):
                return False
    return True


def test_deterministic_under_random_state():
    a = simulate_session(duration_s=6.0, random_state=123)
    b = simulate_session(duration_s=6.0, random_state=123)
    c = simulate_session(duration_s=6.0, random_state=124)
    assert _same_streams(a, b)
    assert np.array_equal(a.truth.targets, b.truth.targets, equal_nan=True)
    assert not _same_streams(a, c)
    gen = simulate_session(duration_s=6.0, random_state=np.random.default_rng(123))
    assert _same_streams(a, gen)


def test_parts_draw_independently():
    a = simulate_session(duration_s=6.0, random_state=9, hx711_rate=80)
    b = simulate_session(duration_s=6.0, random_state=9, hx711_rate=10)
    for name in ("imu", "polaris"):
        assert np.array_equal(a.streams[name].host_ns, b.streams[name].host_ns)
        assert np.array_equal(
            a.streams[name]["quaternion" if name == "imu" else "tool/translation"],
            b.streams[name]["quaternion" if name == "imu" else "tool/translation"],
            equal_nan=True,
        )
    assert len(a.streams["hx711"]) > 4 * len(b.streams["hx711"])


def test_given_surgeon_and_tasks():
    surgeon = Surgeon(name="steady", tremor_deg=0.0, speed=0.8)
    s = simulate_session(
        duration_s=8.0, random_state=1, surgeon=surgeon, tasks=["suturing"]
    )
    assert s.surgeon is surgeon
    assert s.truth.task_names == ("suturing",)
    assert np.all(s.truth.task == 0)
    assert s.params["surgeon"]["name"] == "steady"


def test_surgeons_differ():
    a, b = Surgeon.random(0), Surgeon.random(1)
    assert a.hand_length_mm != b.hand_length_mm
    assert not np.allclose(a.synergies, b.synergies)
    assert 8.0 <= a.tremor_hz <= 12.0
    back = Surgeon.from_dict(a.to_dict())
    assert np.array_equal(back.synergies, a.synergies) and back.speed == a.speed
    with pytest.raises(ValueError, match="rest_posture_deg"):
        Surgeon(rest_posture_deg=np.zeros(3))
    with pytest.raises(ValueError, match="speed"):
        Surgeon(speed=0.0)
    with pytest.raises(TypeError, match="unknown Surgeon parameters"):
        a.replace(tempo=2.0)


def test_tremor_sits_in_the_physiological_band():
    calm = Surgeon(tremor_deg=0.0)
    shaky = Surgeon(tremor_deg=0.5, tremor_hz=10.0)
    t = np.arange(0.0, 20.0, 0.005)
    joints = [
        simulate_session(
            duration_s=20.0, random_state=8, surgeon=s, static_pose_s=0.0
        ).truth.evaluate(t)["joint_angles"]
        for s in (calm, shaky)
    ]
    diff = joints[1] - joints[0]
    assert np.sqrt(np.mean(diff[:, :13] ** 2)) == pytest.approx(0.5, rel=0.4)
    spectrum = np.abs(np.fft.rfft(diff[:, 1])) ** 2
    freq = np.fft.rfftfreq(t.size, 0.005)
    band = (freq > 8.0) & (freq < 12.0)
    assert spectrum[band].sum() > 0.9 * spectrum.sum()


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"hx711_rate": 40}, "hx711_rate must be 10 or 80.*40"),
        ({"imu_mode": "mag"}, "imu_mode.*'mag'"),
        ({"tasks": ("sewing",)}, "tasks must be.*sewing"),
        ({"duration_s": -1.0}, "duration_s.*-1.0"),
        ({"board_rate": 0}, "board_rate"),
        ({"clock_drift_ppm": {"camera": 1.0}}, "unknown devices.*camera"),
        ({"jitter_s": {"board": 0.01}}, "jitter_s.*exceeds latency_s"),
        ({"occlusion_per_min": (1.0, -1.0)}, "occlusion_per_min"),
        ({"static_pose_s": 5.0, "duration_s": 5.0}, "static_pose_s"),
        ({"surgeon": "alice"}, "surgeon must be a Surgeon"),
        ({"random_state": -3}, "random_state"),
    ],
)
def test_bad_parameters_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        simulate_session(**{"duration_s": 4.0, **kwargs})


def test_custom_hand_model_needs_the_glove_sensors():
    from handtool.hand import HandModel, Joint, Sensor

    tiny = HandModel(
        sensors=(Sensor("forearm"), Sensor("hand", "forearm")),
        joints=(Joint("wr_j1", "forearm", "hand", 0),),
    )
    with pytest.raises(ValueError, match="lacks the sensors"):
        simulate_session(duration_s=4.0, hand_model=tiny)
    # other ranges and sequences are fine; other joint names are not
    default = default_hand_model()
    wide = HandModel(
        sensors=default.sensors,
        joints=tuple(
            Joint(
                j.name,
                j.parent,
                j.child,
                j.component,
                j.seq,
                (j.range_deg[0] - 5, j.range_deg[1] + 5),
            )
            for j in default.joints
        ),
        name="wide",
    )
    s = simulate_session(duration_s=4.0, hand_model=wide, random_state=0)
    assert s.params["hand_model"] == "wide"
    renamed = HandModel(
        sensors=default.sensors,
        joints=tuple(
            Joint(f"x{k}", j.parent, j.child, j.component, j.seq)
            for k, j in enumerate(default.joints)
        ),
    )
    with pytest.raises(ValueError, match="drives the default glove's joints"):
        simulate_session(duration_s=4.0, hand_model=renamed)


def test_jaw_gauge_inverse():
    gauge = JawGauge(offset=1000.0, gain=-2500.0, nonlinearity=-0.07)
    jaw = np.linspace(0.0, 30.0, 31)
    assert np.allclose(gauge.jaw(gauge.counts(jaw)), jaw, atol=1e-9)
    assert np.all(np.diff(gauge.counts(jaw)) < 0)


# ------------------------------------------------------------------ Dataset
@pytest.fixture(scope="module")
def small():
    return make_hand_tool_dataset(
        n_sessions=3, n_surgeons=2, duration_s=8.0, random_state=0
    )


def test_dataset_shape_and_names(small):
    assert small.X.shape == (720, 15) and small.y.shape == (720, 4)
    assert small.target_names == TARGET_NAMES == ("roll", "pitch", "yaw", "jaw")
    assert small.feature_names == default_hand_model().joint_names
    assert small.n_sessions == 3 and sorted(set(small.groups)) == [0, 1, 2]
    assert small.meta["session_surgeon"] == [0, 0, 1]  # consecutive sessions
    assert np.array_equal(small.meta["rows"]["surgeon"], np.repeat([0, 0, 1], 240))
    assert small.t[:3].tolist() == pytest.approx([0.0, 1 / 30, 2 / 30])
    assert small.meta["tool_euler_seq"] == TOOL_EULER_SEQ
    assert np.all((small.y[:, 3] > -1.0) & (small.y[:, 3] < 31.0))
    # measured targets: the tracker's and the gauge's noise, nothing more
    err = angle_difference(small.y, small.y_true)
    assert 0.02 < np.sqrt(np.mean(err[:, :3] ** 2)) < 0.3


def test_default_dataset_is_about_ten_thousand_rows():
    ds = make_hand_tool_dataset(random_state=0)
    assert 9000 <= len(ds) <= 11000
    assert ds.n_sessions >= 4 and len(set(ds.meta["session_surgeon"])) >= 3
    assert len(set(ds.meta["session_names"])) == ds.n_sessions
    # each surgeon records consecutive sessions, so a session-held-out fold
    # tests a new session of a surgeon seen in training
    assert ds.meta["session_surgeon"] == [0, 0, 1, 1, 2, 2]


def test_default_dataset_reproduces_the_studys_ordering():
    """On sessions held out a 2x20 network beats ridge and a tree; random splits flatter.

    The default sessions at 10 Hz (a third of the rows, the same physics) keep
    it fast. Over random_state 0-11 the network's held-out error is 0.76-0.90
    of ridge's and under half the tree's, and a random split gives it 0.6-0.75
    of its held-out error; docs/guide/simulator.md has the study on the full
    default.
    """
    from sklearn.compose import TransformedTargetRegressor
    from sklearn.linear_model import Ridge
    from sklearn.model_selection import GroupKFold, train_test_split
    from sklearn.neural_network import MLPRegressor
    from sklearn.pipeline import make_pipeline
    from sklearn.preprocessing import StandardScaler
    from sklearn.tree import DecisionTreeRegressor

    data = make_hand_tool_dataset(rate=10.0, random_state=0)
    X, y = data.X, data.y

    def mlp():
        net = MLPRegressor(
            hidden_layer_sizes=(20, 20),
            learning_rate_init=3e-3,
            max_iter=300,
            random_state=0,
        )
        return TransformedTargetRegressor(
            make_pipeline(StandardScaler(), net), transformer=StandardScaler()
        )

    models = {
        "mlp": mlp,
        "ridge": lambda: make_pipeline(StandardScaler(), Ridge()),
        "tree": lambda: DecisionTreeRegressor(random_state=0),
    }

    def rmse(model, train, test):
        pred = model.fit(X[train], y[train]).predict(X[test])
        err = angle_difference(pred, y[test])
        return np.mean(np.sqrt(np.mean(err**2, axis=0)))  # mean over the targets

    folds = list(GroupKFold(3).split(X, y, data.groups))
    held = {k: np.mean([rmse(m(), a, b) for a, b in folds]) for k, m in models.items()}
    assert held["mlp"] < 0.95 * held["ridge"]
    assert held["mlp"] < 0.6 * held["tree"]
    assert 1.0 < held["mlp"] < 5.0  # a few degrees: above the floor, plausible
    train, test = train_test_split(np.arange(len(data)), test_size=0.2, random_state=0)
    assert rmse(mlp(), train, test) < 0.8 * held["mlp"]


def test_quaternion_dataset_feeds_joint_angles_in_a_pipeline(small):
    from sklearn.linear_model import Ridge
    from sklearn.pipeline import make_pipeline

    from handtool.preprocessing import JointAngles

    q = make_hand_tool_dataset(
        n_sessions=3,
        n_surgeons=2,
        duration_s=8.0,
        random_state=0,
        representation="quaternions",
    )
    assert q.X.shape == (720, 48)
    assert q.feature_names == default_hand_model().quaternion_feature_names
    assert np.allclose(JointAngles().fit_transform(q.X), small.X, atol=1e-9)
    assert np.array_equal(q.y, small.y)
    pipe = make_pipeline(JointAngles(), Ridge()).fit(q.X, q.y)
    assert pipe.predict(q.X[:5]).shape == (5, 4)


def test_raw_quaternions_need_each_sessions_static_pose(small):
    from handtool.preprocessing import JointAngles

    raw = make_hand_tool_dataset(
        n_sessions=3,
        n_surgeons=2,
        duration_s=8.0,
        random_state=0,
        representation="quaternions",
        calibrated=False,
    )
    assert raw.meta["static_pose"].shape == (3, 48)
    for g in range(3):
        rows = raw.groups == g
        ja = JointAngles(static_pose=raw.meta["static_pose"][g]).fit(raw.X[rows])
        err = angle_difference(ja.transform(raw.X[rows]), small.X[rows])
        assert (
            np.sqrt(np.mean(err**2)) < 0.6
        )  # the calibrated X keeps a capture residual
        assert (
            np.sqrt(
                np.mean(
                    angle_difference(
                        JointAngles().fit_transform(raw.X[rows]), small.X[rows]
                    )
                    ** 2
                )
            )
            > 3
        )


def test_dataset_save_load_csv(tmp_path, small):
    path = small.save(tmp_path / "sim")
    assert path.suffix == ".npz"
    back = Dataset.load(path)
    for key in ("X", "y", "groups", "t", "y_true"):
        assert np.array_equal(getattr(back, key), getattr(small, key))
    assert back.feature_names == small.feature_names
    assert back.meta["session_names"] == small.meta["session_names"]
    assert np.array_equal(back.meta["rows"]["task"], small.meta["rows"]["task"])
    assert back.meta["surgeons"] == small.meta["surgeons"]
    text = small.to_csv(tmp_path / "sim.csv").read_text().splitlines()
    assert text[0].split(",")[:3] == ["t", "session", "ff_j1"]
    assert text[0].endswith("jaw_true") and len(text) == len(small) + 1
    first = text[1].split(",")
    assert first[1] == small.session_names[0]
    assert float(first[2]) == pytest.approx(small.X[0, 0], rel=1e-8)
    np.savez(tmp_path / "other.npz", X=np.zeros(2))
    with pytest.raises(ValueError, match="not a handtool Dataset"):
        Dataset.load(tmp_path / "other.npz")


def test_dataset_concatenate_matches_sessions_by_name(small):
    a = small.select(small.groups == 1)
    b = small.select(small.groups != 1)
    joined = Dataset.concatenate([a, b])
    assert len(joined) == len(small)
    assert joined.n_sessions == 3
    names = np.asarray(joined.session_names)[joined.groups]
    assert sorted(names.tolist()) == sorted(
        np.asarray(small.session_names)[small.groups].tolist()
    )
    assert joined.meta["rate"] == 30.0 and len(joined.meta["parts"]) == 2
    assert np.array_equal(
        np.sort(joined.meta["rows"]["task"]), np.sort(small.meta["rows"]["task"])
    )
    other = make_hand_tool_dataset(n_sessions=1, duration_s=2.0, random_state=99)
    assert Dataset.concatenate([small, other]).n_sessions == 4
    with pytest.raises(ValueError, match="same columns"):
        Dataset.concatenate(
            [
                small,
                make_hand_tool_dataset(
                    n_sessions=1, duration_s=1.0, representation="quaternions"
                ),
            ]
        )


def test_dataset_rejects_bad_input():
    good = {
        "X": np.zeros((2, 1)),
        "y": np.zeros((2, 4)),
        "groups": [0, 1],
        "t": [0.0, 0.1],
        "feature_names": ["a"],
    }
    Dataset(**good)
    with pytest.raises(ValueError, match=r"X\[1, 0\] = nan"):
        Dataset(**{**good, "X": [[0.0], [np.nan]]})
    with pytest.raises(ValueError, match="y has 1 rows"):
        Dataset(**{**good, "y": np.zeros((1, 4))})
    with pytest.raises(ValueError, match="integer session indices"):
        Dataset(**{**good, "groups": ["a", "b"]})
    with pytest.raises(ValueError, match="feature_names has 2"):
        Dataset(**{**good, "feature_names": ["a", "b"]})
    with pytest.raises(ValueError, match="session_names"):
        Dataset(**good, meta={"session_names": ["only-one"]})
    with pytest.raises(ValueError, match=r"meta\['rows'\]\['mask'\]"):
        Dataset(**good, meta={"rows": {"mask": [1, 2, 3]}})


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"representation": "euler"}, "representation"),
        ({"n_sessions": 0}, "n_sessions"),
        ({"rate": 0.0}, "rate"),
        ({"surgeons": []}, "surgeons"),
        ({"imu_noise_deg": -1.0}, "imu_noise_deg"),
    ],
)
def test_make_dataset_bad_parameters(kwargs, match):
    with pytest.raises(ValueError, match=match):
        make_hand_tool_dataset(**{"duration_s": 1.0, **kwargs})


def test_dataset_tasks_are_the_requested_ones():
    ds = make_hand_tool_dataset(
        n_sessions=1, duration_s=4.0, random_state=2, tasks=("cutting",)
    )
    assert ds.meta["task_names"] == ["cutting"] and set(ds.meta["rows"]["task"]) == {0}
    assert set(TASKS) == {"cutting", "suturing", "knotting"}


def test_magnetic_jumps_hit_only_the_sensors_near_the_instrument():
    calm = simulate_session(duration_s=20.0, random_state=6, static_pose_s=0.0)
    jumpy = simulate_session(
        duration_s=20.0, random_state=6, static_pose_s=0.0, magnetic_jumps_per_min=20.0
    )
    names = calm.hand_model.sensor_names
    qa, qb = calm.streams["imu"]["quaternion"], jumpy.streams["imu"]["quaternion"]
    ok = calm.streams["imu"]["valid"].all(axis=1) & jumpy.streams["imu"]["valid"].all(
        axis=1
    )
    for i, name in enumerate(names):
        diff = geodesic_angle(_rot(qa[ok, i]), _rot(qb[ok, i]))
        if name in ("ff_distal", "th_distal", "ff_middle", "th_proximal", "mf_distal"):
            assert diff.max() > 1.0, name
        else:
            assert diff.max() < 1e-6, name


def test_tool_angles_from_the_polaris_stream_match_the_truth(session):
    pol, truth = session.streams["polaris"], session.truth
    q_w, q_t = pol["wrist/quaternion"], pol["tool/quaternion"]
    ok = np.isfinite(q_w).all(axis=1) & np.isfinite(q_t).all(axis=1)
    rel = _rot(q_w[ok]).inv() * _rot(q_t[ok])
    measured = rel.as_euler(TOOL_EULER_SEQ, degrees=True)
    true = truth.evaluate(truth.sample_times["polaris"][ok])["tool_angles"]
    err = angle_difference(measured, true)
    # two markers' 0.1 deg noise, split over three angles
    assert 0.03 < np.sqrt(np.mean(err**2)) < 0.3
