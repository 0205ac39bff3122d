"""End to end: simulator -> emulators -> real drivers -> Recorder -> SIGKILL ->
recovered file -> alignment, checked against the simulator's truth.

One subprocess plays a simulated session on the glove board emulator (a pty)
and the Polaris emulator (TCP), opens both with the production drivers and
records them with the Recorder; the test kills it with SIGKILL mid-session.
The unfinished file must read back with all but the last second, and
aligning it must recover the emulated board clock drift, the lag between
glove and tracker, and targets that match the simulator's truth.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from handtool.alignment import align_session, build_dataset
from handtool.calibration import fit_jaw_calibration
from handtool.datasets import TOOL_EULER_SEQ, simulate_session
from handtool.recording import read_session
from handtool.rotations import angle_difference
from handtool.timeseries import Stream

TESTS = Path(__file__).parent
#: The board clock the emulator reports runs this fast (ppm).
BOARD_DRIFT_PPM = 150.0
RECORD_S = 16.0


def make_sim():
    """The simulated session both the child and the test use (deterministic)."""
    return simulate_session(
        duration_s=45.0,
        random_state=11,
        imu_noise_deg=0.3,
        static_pose_s=0.0,
        clock_drift_ppm={"board": 0.0, "polaris": 0.0},
        occlusion_per_min=(0.0, 12.0),
    )


def jaw_for(sim):
    angles = np.repeat([0.0, 10.0, 20.0, 30.0], 20)
    rng = np.random.default_rng(1)
    counts = sim.truth.jaw_gauge.counts(angles) + rng.normal(0, 20, len(angles))
    return fit_jaw_calibration(counts, angles)


def board_streams(sim, start_s: float) -> tuple[Stream, Stream]:
    """The glove's streams from ``start_s`` (true time), on a drifting board clock."""
    imu, hx = sim.streams["imu"], sim.streams["hx711"]
    off_us = sim.truth.clocks["board"].offset_s * 1e6
    k0 = int(np.searchsorted(sim.truth.sample_times["imu"], start_s))

    def drift(us):
        return np.round(
            off_us + (np.asarray(us) - off_us) * (1 + BOARD_DRIFT_PPM * 1e-6)
        ).astype(np.int64)

    imu = imu.select(slice(k0, None))
    imu = imu.with_fields({"device_time_us": drift(imu["device_time_us"])})
    first = imu["device_time_us"][0]
    hx = hx.with_fields({"device_time_us": drift(hx["device_time_us"])})
    hx = hx.select(hx["device_time_us"] >= first - 200_000)
    return imu, hx


def poses_stream(sim) -> Stream:
    """Polaris poses played by their true instants (a camera's frame clock)."""
    pol = sim.streams["polaris"]
    t = sim.truth.sample_times["polaris"]
    return Stream(
        name="polaris",
        host_ns=sim.truth.host_t0_ns + np.round(t * 1e9).astype(np.int64),
        counter=pol.counter,
        fields=pol.fields,
        units=pol.units,
    )


_CHILD = """
import sys, tempfile, time
from pathlib import Path
sys.path.insert(0, {tests!r})
from test_recording_e2e import make_sim, board_streams, poses_stream, jaw_for
from handtool.devices.imu_board import BoardEmulator, IMUBoard
from handtool.devices.polaris import Polaris, PolarisEmulator, synthetic_rom
from handtool.recording import Recorder

sim = make_sim()
roms = Path(tempfile.mkdtemp())
tools = {{}}
for name in ("wrist", "tool"):
    (roms / f"{{name}}.rom").write_bytes(synthetic_rom(name))
    tools[name] = str(roms / f"{{name}}.rom")
camera_emu = PolarisEmulator(poses=poses_stream(sim), loop=False, reset_delay=0.0)
camera_srv = camera_emu.serve_tcp()
camera = Polaris(camera_srv.device_url("polaris"), tools=tools, init_delay=0, comm_delay=0.005,
                 reset_frame_counter=True)
camera.open()
a = time.monotonic()
t_first = float(sim.truth.sample_times["polaris"][0])
imu, hx = board_streams(sim, t_first + (time.monotonic() - a) + 0.01)
glove_emu = BoardEmulator(imu=imu, hx711=hx, loop=False)
glove_srv = glove_emu.serve_pty()
glove = IMUBoard(glove_srv.device_url("imu-board")).open()
# fsync=False: the page cache outlives SIGKILL; a slow fsync on a busy disk
# would only delay the flushes the test counts on.
rec = Recorder({{"glove": glove, "camera": camera}}, {path!r}, flush_interval=0.5,
               fsync=False,
               calibrations={{"jaw": jaw_for(sim)}}, notes="end to end")
rec.start()
print("recording", flush=True)
time.sleep(300)
"""


@pytest.fixture(scope="module")
def killed(tmp_path_factory):
    """Record in a subprocess, SIGKILL it, return (file, kill time, sim)."""
    path = tmp_path_factory.mktemp("e2e") / "killed.mcap"
    code = _CHILD.format(tests=str(TESTS), path=str(path))
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-c", textwrap.dedent(code)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        line = proc.stdout.readline().strip()
        if line != "recording":
            proc.kill()
            pytest.fail(
                f"the recording child failed to start: {line!r} {proc.stderr.read()}"
            )
        time.sleep(RECORD_S)
        t_kill = time.monotonic_ns()
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        proc.kill()
    return path, t_kill, make_sim()


def test_killed_recording_reads_back_all_but_the_last_second(killed):
    path, t_kill, _ = killed
    rec = read_session(path)
    assert not rec.report.complete
    assert "no footer" in " ".join(rec.report.problems)
    assert rec.notes == "end to end"
    assert set(rec.devices) == {"glove", "camera"}
    assert rec.devices["camera"]["plugin"] == "polaris"
    for name, rate in (("imu", 100.0), ("polaris", 60.0), ("hx711", 80.0)):
        s = rec.streams[name]
        assert s.host_ns[-1] >= t_kill - 1e9 - 2e9 / rate, name
        assert len(s) > 0.8 * rate * (RECORD_S - 1), name
        step = np.diff(s.counter)
        if name == "polaris":
            # polling misses a camera frame when the host is slow to ask (the
            # driver counts it as dropped): how often is the machine's load,
            # not the recorder's; the recording itself keeps every frame it was
            # given, in order, once (the count bound above bounds the misses)
            assert (step >= 1).all() and (step == 1).mean() > 0.8
        else:  # one unbroken run of device counters: nothing lost in between
            np.testing.assert_array_equal(step, 1, err_msg=name)
    assert rec.calibration("jaw")["angles_deg"] == [0.0, 10.0, 20.0, 30.0]


def test_aligned_recording_recovers_drift_lag_and_targets(killed):
    path, _, sim = killed
    truth = sim.truth
    rec = read_session(path)
    al = align_session(rec, lowpass_hz=None)
    # the board clock's emulated drift; the camera's frame clock is exact.
    # 14 s of an emulator's tick pacing and a busy machine's scheduling pin a
    # drift to some tens of ppm (0.5 ms over the take; the simulator tests
    # check it to a few ppm)
    assert al.clocks["imu"].drift_ppm == pytest.approx(BOARD_DRIFT_PPM, abs=60.0)
    assert abs(al.clocks["polaris"].drift_ppm) < 60.0
    # each stream: where the clock model puts a sample, minus its true instant
    imu, pol = rec.streams["imu"], rec.streams["polaris"]
    k = np.searchsorted(sim.streams["imu"].counter, imu.counter)
    np.testing.assert_array_equal(sim.streams["imu"].counter[k], imu.counter)
    t_imu, ok_imu = al.clocks["imu"].times(imu)
    late_glove = t_imu[ok_imu] - (
        truth.host_t0_ns + truth.sample_times["imu"][k][ok_imu] * 1e9
    )
    # with TSTART:80 the camera's frame number is the index of the pose shown
    frame = pol.counter
    seen = np.isfinite(pol["wrist/quaternion"]).all(axis=1)
    np.testing.assert_allclose(
        pol["wrist/quaternion"][seen],
        sim.streams["polaris"]["wrist/quaternion"][frame[seen]],
        atol=1e-6,
    )
    t_pol, ok_pol = al.clocks["polaris"].times(pol)
    late_tracker = t_pol[ok_pol] - (
        truth.host_t0_ns + truth.sample_times["polaris"][frame[ok_pol]] * 1e9
    )
    # the clock models are straight lines through the true instants
    for late in (late_glove, late_tracker):
        assert np.ptp(late) < 1e6
    lag_truth = (np.median(late_tracker) - np.median(late_glove)) / 1e9
    assert al.lag.confident, str(al.lag)
    assert abs(al.lag.lag_s - lag_truth) < 1e-3, (str(al.lag), lag_truth)

    ds = build_dataset(rec, lowpass_hz=None)  # the jaw calibration recorded with it
    assert ds.meta["dropped"]["tool"] > 0  # the occlusions
    t_true = (
        ds.meta["rows"]["host_ns"] - np.median(late_glove) - truth.host_t0_ns
    ) / 1e9
    want = truth.evaluate(t_true)
    held = np.isfinite(want["targets"]).all(axis=1)
    err = angle_difference(ds.y[held], want["targets"][held])
    rmse = np.sqrt(np.mean(err**2, axis=0))
    assert (rmse[:3] < 0.2).all(), rmse  # 0.1 deg marker noise, 60 Hz interpolation
    assert rmse[3] < 0.5, rmse
    # a row is never interpolated across an occlusion: both neighbouring
    # frames of every row saw the tool
    tool_seen = np.isfinite(pol["tool/quaternion"]).all(axis=1)
    t_pol_shifted = t_pol - round(al.lag_applied_s * 1e9)
    i = np.searchsorted(t_pol_shifted, ds.meta["rows"]["host_ns"], side="right") - 1
    assert tool_seen[i].all() and tool_seen[np.minimum(i + 1, len(pol) - 1)].all()
    rel = Rotation.from_quat(want["relative_quaternion"][held], scalar_first=True)
    assert TOOL_EULER_SEQ == "xyz" and len(rel) == held.sum()
