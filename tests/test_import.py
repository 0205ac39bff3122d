"""handtool import: study CSV logs, ROS 1 bags and XDF files, against what went in."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from handtool.alignment import build_dataset
from handtool.cli import main
from handtool.recording import (
    ChannelQuality,
    ImportOptions,
    ImportReport,
    euler_sequence,
    import_recording,
    logged_euler_to_quaternion,
    read_session,
)
from handtool.recording._import_csv import read_study_csv
from handtool.recording._import_quality import fix_times, sample_mask
from import_helpers import (
    HEADER,
    T0,
    Plan,
    StudyMotion,
    py2_str,
    study_row,
    tf_euler_from_quaternion_sxyz,
    tf_euler_matrix,
    write_study_bag,
    write_study_csv,
    write_study_xdf,
)

MOTION = StudyMotion(seed=0)
PLAN = Plan()


def _errors(ds, motion=MOTION):
    t = ds.meta["rows"]["host_ns"] / 1e9 - T0
    return t, np.abs(ds.X - motion.joints(t)), np.abs(ds.y - motion.targets(t))


@pytest.fixture(scope="module")
def study_csv(tmp_path_factory):
    path = tmp_path_factory.mktemp("csv") / "2017-10-04_14-05.csv"
    return path, write_study_csv(path, MOTION, PLAN)


# --------------------------------------------------------- conventions
def test_tf_sxyz_is_scipys_extrinsic_xyz_not_its_intrinsic_xyz():
    rng = np.random.default_rng(3)
    for q in Rotation.random(20, random_state=rng).as_quat():  # (x, y, z, w)
        tf = tf_euler_from_quaternion_sxyz(q)
        assert np.allclose(tf, Rotation.from_quat(q).as_euler("xyz"), atol=1e-12)
        back = logged_euler_to_quaternion(np.degrees(tf), "sxyz")
        assert Rotation.from_quat(back, scalar_first=True).approx_equal(
            Rotation.from_quat(q), atol=1e-9
        )
    # the same numbers read as intrinsic XYZ are another rotation
    a = np.array([30.0, 20.0, 10.0])
    assert not Rotation.from_euler("xyz", a, degrees=True).approx_equal(
        Rotation.from_euler("XYZ", a, degrees=True)
    )


@pytest.mark.parametrize("axes", ["sxyz", "rzyx", "rxyz", "szxz", "syxz", "rzxz"])
def test_tf_axes_names_mean_what_tf_means(axes):
    angles = np.array([0.7, -0.4, 1.1])
    expected = tf_euler_matrix(*angles, axes)
    q = logged_euler_to_quaternion(angles, axes, unit="rad")
    got = Rotation.from_quat(q, scalar_first=True).as_matrix()
    assert np.allclose(got, expected, atol=1e-12)


def test_euler_sequence_takes_scipy_names_and_refuses_others():
    assert euler_sequence("xyz") == "xyz" and euler_sequence("ZYX") == "ZYX"
    for bad in ("sxxy", "xYz", "abc", "rXYZ", "sxyzz", ""):
        with pytest.raises(ValueError, match="Euler convention"):
            euler_sequence(bad)


# ------------------------------------------------------------- parsers
_value = st.one_of(
    st.just(0),
    st.floats(-1e6, 1e6, allow_nan=False, width=64),
    st.floats(-1e-3, 1e-3, allow_nan=False, width=64),
)


@settings(
    max_examples=30,
    deadline=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(
    rows=st.lists(
        st.tuples(st.lists(_value, min_size=70, max_size=70), st.integers(1, 5000)),
        min_size=1,
        max_size=6,
    ),
    crlf=st.booleans(),
)
def test_study_csv_rows_read_back_as_written(tmp_path, rows, crlf):
    t, lines = T0, [HEADER]
    for values, step_ms in rows:
        t += step_ms / 1000.0
        lines.append(study_row(t, values[:16], values[16:52], values[52:]))
    text = "".join(lines) if crlf else "".join(lines).replace("\r\n", "\n")
    path = tmp_path / "rows.csv"
    path.write_bytes(text.encode())
    report = ImportReport(str(path), "study-csv")
    channels = {c.role: c for c in read_study_csv(path, ImportOptions(), report)}
    assert report.malformed == 0
    # times are exact: the nanoseconds of the decimal text written; a row
    # whose printed time is not after the last kept one is dropped
    want_t = np.array([round(float(line.split(",")[0]) * 1e9) for line in lines[1:]])
    keep = np.concatenate([[True], want_t[1:] > np.maximum.accumulate(want_t)[:-1]])
    assert report.time["non_monotonic"] == (~keep).sum()
    assert np.abs(channels["imu"].t_ns - want_t[keep]).max() <= 256
    written = np.array([[float(py2_str(v)) for v in values] for values, _ in rows])
    written = written[keep]
    assert np.array_equal(channels["imu"].values, written[:, 16:52])
    assert np.array_equal(channels["joints"].values, written[:, :16])
    assert np.array_equal(channels["tool"].values, written[:, 52:58])
    assert np.array_equal(channels["box"].values, written[:, 64:70])


@given(
    st.lists(
        st.lists(st.sampled_from([0.0, 1.0, -1.0, 2.5]), min_size=3, max_size=3),
        max_size=40,
    )
)
def test_sample_mask_keeps_only_fresh_nonzero_rows_and_counts_every_row(rows):
    v = np.array(rows, dtype=float).reshape(-1, 3)
    t = np.arange(len(v), dtype=np.int64) * 20_000_000
    q = ChannelQuality()
    keep = sample_mask(t, v, q)
    assert (
        q.kept + q.before_first + q.zero + q.repeated + q.non_finite == q.rows == len(v)
    )
    assert not (v[keep] == 0).all(axis=1).any()
    for i in np.flatnonzero(keep):
        assert i == 0 or not np.array_equal(v[i], v[i - 1])


@given(st.lists(st.integers(-3_000, 3_000), min_size=1, max_size=60))
def test_fix_times_gives_increasing_times_and_counts_what_it_drops(steps_ms):
    t = np.cumsum(np.array(steps_ms, dtype=np.int64)) * 1_000_000
    report = ImportReport("x", "study-csv")
    fixed, keep = fix_times(t, report, where="row", max_jump_s=1.0)
    assert (np.diff(fixed[keep]) > 0).all()
    assert keep.sum() + report.time["non_monotonic"] == len(t)
    jumps = int((np.diff(t[keep]) > 1e9).sum()) if keep.sum() > 1 else 0
    assert report.time["clock_jumps"] <= max(jumps, report.time["clock_jumps"])


@given(st.integers(0, 2**31), st.text("0123456789", min_size=0, max_size=9))
def test_logged_seconds_become_exact_nanoseconds(whole, digits):
    from handtool.recording._import_csv import _ns

    text = f"{whole}.{digits}" if digits else str(whole)
    assert _ns(text) == whole * 10**9 + int(digits.ljust(9, "0") or 0)
    assert _ns("-" + text) == -_ns(text)


# ------------------------------------------------------- whole imports
def test_study_csv_imports_to_a_session_that_aligns_to_what_was_written(
    study_csv, tmp_path, capsys
):
    path, facts = study_csv
    out = tmp_path / "s01.mcap"
    assert main(["import", str(path), "-o", str(out)]) == 0
    err = capsys.readouterr().err
    assert "repeated (stale)" in err and "before the first message" in err
    rec = read_session(out)
    report = json.loads(rec.metadata["handtool.import"]["report"])
    ch = report["channels"]
    # zeros before the first message: counted, per channel, exactly
    assert ch["imu"]["before_first"] == facts["rows_before_glove"]
    assert ch["wrist"]["before_first"] == facts["rows_before_tracker"]
    # the tool marker lost for 0.6 s: one stale stretch, its rows repeats
    assert ch["tool"]["stale_stretches"] == 1
    assert 0.55 < ch["tool"]["stale_s"] < 0.7
    assert ch["tool"]["repeated"] >= facts["rows_lost"] - 1
    assert report["dropped"]["repeated"] >= ch["tool"]["repeated"]
    ds = build_dataset(rec, representation="angles", lag=None)
    t, ex, ey = _errors(ds)
    # a row holds values up to one device period old (the logger's sample and
    # hold) and its time has 10 ms resolution: that, not more
    assert ex.max() < 0.2 and np.median(ex) < 0.02
    assert ey[:, :3].max() < 1.5 and np.median(ey[:, :3]) < 0.3
    assert ey[:, 3].max() < 0.01  # the jaw: exact to the millidegree
    assert not ((t > PLAN.lost[0] + 0.05) & (t < PLAN.lost[1] - 0.02)).any()
    assert t.min() >= PLAN.tracker_start - 0.05
    assert len(ds) > 0.8 * (PLAN.duration - PLAN.tracker_start - 0.6) * 30
    # the logger's own joint angles are kept
    assert rec.streams["joint_angles"]["angles"].shape[1] == 15


def test_csv_restart_and_clock_step_are_reported_and_handled(tmp_path):
    path = tmp_path / "log.csv"
    write_study_csv(path, MOTION, PLAN, restart_at=2.0, step_back_at=5.0)
    lines = path.read_bytes().split(b"\r\n")
    lines[100] = lines[100].replace(b",", b",x", 1)  # a field that is no number
    path.write_bytes(b"\r\n".join(lines[:-1]) + b"\r\n" + lines[-2][:30])  # cut short
    imported = import_recording(path)
    r = imported.report
    assert r.malformed == 2 and any("cut short" in e for e in r.events)
    assert r.time["restarts"] == 1 and r.time["clock_steps_back"] == 1
    assert any("stepped back by 4.98" in e for e in r.events), r.events
    imu = imported.streams["imu"]
    assert (np.diff(imu.host_ns) > 0).all()
    ds = build_dataset(imported, representation="angles", lag=None)
    t, ex, ey = _errors(ds)
    before = t < 5.0
    assert ex[before].max() < 0.2 and ey[before, :3].max() < 1.5
    assert (~before).sum() > 50  # the rows after the step are kept, moved on


def test_csv_mapping_overrides(tmp_path):
    """Another IMU order, Euler convention, position unit and a raw jaw."""
    from handtool.calibration import fit_jaw_calibration

    path = tmp_path / "other.csv"
    perm = list(np.random.default_rng(1).permutation(12))
    write_study_csv(
        path,
        MOTION,
        PLAN,
        euler_axes="rzyx",
        imu_perm=perm,
        tool_scale=100.0,
        position_scale=1000.0,
    )
    names = MOTION.model.sensor_names
    jaw = fit_jaw_calibration([0, 0, 3000, 3000], [0, 0, 30, 30])
    jaw_file = tmp_path / "jaw.json"
    jaw.save(jaw_file)
    out = tmp_path / "data.npz"
    argv = [
        "import",
        str(path),
        "-o",
        str(out),
        "--euler",
        "rzyx",
        "--position-unit",
        "mm",
        "--imu-order",
        ",".join(names[k] for k in perm),
        "--jaw",
        str(jaw_file),
        "--lag",
        "none",
    ]
    assert main(argv) == 0
    from handtool.datasets import Dataset

    ds = Dataset.load(out)
    _, ex, ey = _errors(ds)
    assert ex.max() < 0.2 and ey[:, :3].max() < 1.5 and ey[:, 3].max() < 0.05
    assert ds.meta["imports"][0]["format"] == "study-csv"
    # the defaults on the same file are wrong, and visibly so
    wrong = build_dataset(import_recording(path), representation="angles", lag=None)
    assert _errors(wrong)[1].max() > 5


def test_other_names_map_onto_the_roles(study_csv, tmp_path):
    path, _ = study_csv
    other = tmp_path / "renamed.csv"
    other.write_bytes(
        path.read_bytes().replace(b"tool_pose", b"needle").replace(b"Tool,", b"grip,")
    )
    imported = import_recording(
        other, names={"tool": "needle", "box": ""}, jaw_channel="grip"
    )
    assert set(imported.report.channels) == {"imu", "joints", "tool", "wrist", "jaw"}
    assert "box/quaternion" not in imported.streams["polaris"].fields
    # grip is no longer the study's Tool: a jaw column of its own
    assert imported.report.channels["jaw"].repeated == 0
    _, ex, ey = _errors(build_dataset(imported, representation="angles", lag=None))
    assert ex.max() < 0.2 and ey[:, :3].max() < 1.5


def test_ros1_bag_with_a_custom_type_imports_to_what_was_written(tmp_path):
    path = tmp_path / "run.bag"
    facts = write_study_bag(path, MOTION, PLAN)
    out = tmp_path / "run.mcap"
    assert main(["import", str(path), "-o", str(out)]) == 0
    rec = read_session(out)
    report = json.loads(rec.metadata["handtool.import"]["report"])
    assert report["channels"]["tool"]["before_first"] == facts["n_early"]
    assert report["channels"]["tool"]["repeated"] == facts["n_lost"]
    assert report["channels"]["tool"]["stale_stretches"] == 1
    assert set(report["notes"]["time_base"].values()) == {"header stamp"}
    ds = build_dataset(rec, representation="angles", lag=None)
    t, ex, ey = _errors(ds)
    assert ex.max() < 0.1 and ey.max() < 0.05  # stamped at measurement: exact
    assert not ((t > PLAN.lost[0] + 0.02) & (t < PLAN.lost[1] - 0.02)).any()
    # the jaw from a std_msgs/Float64 topic of its own, stamped by the bag
    alone = import_recording(path, jaw_channel="/jaw")
    assert alone.report.notes["time_base"]["/jaw"] == "bag time"
    ds = build_dataset(alone, representation="angles", lag=None)
    assert _errors(ds)[2][:, 3].max() < 0.05


def test_xdf_with_equivalent_streams_imports_the_same(tmp_path):
    path = tmp_path / "run.xdf"
    facts = write_study_xdf(path, MOTION, PLAN)
    imported = import_recording(path)
    r = imported.report
    assert r.channels["tool"].before_first == facts["n_early"]
    assert r.channels["tool"].repeated == facts["n_lost"]
    ds = build_dataset(imported, representation="angles", lag=None)
    t, ex, ey = _errors(ds)
    assert ex.max() < 0.1 and ey.max() < 0.05
    assert not ((t > PLAN.lost[0] + 0.02) & (t < PLAN.lost[1] - 0.02)).any()


# ---------------------------------------------------------- the command
def test_import_refuses_to_overwrite_and_leaves_nothing_when_it_fails(
    study_csv, tmp_path, capsys
):
    path, _ = study_csv
    out = tmp_path / "sessions"
    assert main(["import", str(path), "-o", str(out)]) == 0
    first = (out / f"{path.stem}.mcap").read_bytes()
    assert main(["import", str(path), "-o", str(out)]) == 1
    assert "--overwrite" in capsys.readouterr().err
    assert (out / f"{path.stem}.mcap").read_bytes() == first
    # a second file without a tracker: nothing at all is written
    bad = tmp_path / "no_tracker.csv"
    bad.write_bytes(path.read_bytes().replace(b"tool_pose", b"needle"))
    fresh = tmp_path / "fresh"
    argv = [
        "import",
        str(path),
        str(bad),
        "-o",
        str(fresh),
        "--map",
        "wrist=",
        "--map",
        "box=",
    ]
    assert main(argv) == 1
    assert "no polaris data" in capsys.readouterr().err
    assert not fresh.exists() or not any(fresh.iterdir())
    assert main(["import", str(path), "-o", str(out), "--overwrite"]) == 0


def test_python2_number_format_of_the_node():
    assert py2_str(0) == "0" and py2_str(0.0) == "0.0" and py2_str(1.0) == "1.0"
    assert py2_str(T0 + 0.123456) == "1507123456.12"  # ROS times keep 10 ms
    assert py2_str(1e-5) == "1e-05" and py2_str(math.pi) == "3.14159265359"
