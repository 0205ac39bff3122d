"""The emulated rig: one surgeon on both devices, hands-free calibration against it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import warnings

import numpy as np
import pytest

from handtool.cli import main
from handtool.cli._emulate import rig_emulator
from handtool.exceptions import DataWarning


@pytest.fixture(scope="module")
def rig():
    """The rig of ``handtool emulate rig``, served in this process (board pty, tracker TCP)."""
    emulator = rig_emulator(seconds=40.0, seed=3, hold_s=2.2)
    urls = emulator.serve("tcp", port=0)
    yield emulator, urls
    emulator.close()


def test_the_rig_serves_a_pty_board_and_a_tracker_url_naming_its_tools(rig):
    _, (board, tracker) = rig
    assert board.startswith("imu-board:///dev/")
    assert tracker.startswith("polaris+tcp://127.0.0.1:")
    assert tracker.endswith("?tools=emulated")


def test_hands_free_calibration_of_jaw_and_pose_on_the_rig(rig, tmp_path, capsys):
    """The bench routine is all the calibrations see: no key, no shortcut."""
    from handtool.calibration import JawCalibration, StaticPose
    from handtool.hand import default_hand_model
    from handtool.preprocessing import JointAngles

    emulator, (board, _) = rig
    jaw_file, pose_file = tmp_path / "jaw.json", tmp_path / "pose.json"
    argv = ["calibrate", "jaw", "--board", board, "--hands-free", "--hold", "1.2"]
    assert main([*argv, "-o", str(jaw_file)]) == 0
    err = capsys.readouterr().err
    assert "hold it still" in err and "leave-one-out error" in err, err
    jaw = JawCalibration.load(jaw_file)
    assert jaw.angles == (0.0, 10.0, 20.0, 30.0)
    assert jaw.meta["hands_free_hold_s"] == 1.2
    gauge = emulator.session.truth.jaw_gauge
    test = np.linspace(1.0, 29.0, 8)
    assert np.abs(jaw.apply(gauge.counts(test)) - test).max() < 0.5

    argv = ["calibrate", "pose", "--board", board, "--hands-free", "-o", str(pose_file)]
    assert main(argv) == 0
    pose = StaticPose.load(pose_file)
    assert emulator.bench_routines == 2  # one per program that opened the board
    # the captured pose zeroes the session's own static pose (hand flat)
    q = emulator._flat[:50].reshape(50, -1)
    zero = JointAngles(static_pose=pose.reference).fit_transform(q)
    assert np.abs(zero).max() < 3.0, np.abs(zero).max()
    assert zero.shape[1] == default_hand_model().n_joints


def test_calibrate_on_a_pipe_is_hands_free_and_keys_still_work(rig, tmp_path):
    """stdin not a terminal: no key is waited for; --keys asks (and says why not)."""
    _, (board, _) = rig
    env = {**os.environ, "HANDTOOL_PROGRESS": "0"}
    argv = [sys.executable, "-m", "handtool.cli", "calibrate", "pose", "--board", board]
    keys = subprocess.run(
        [*argv, "--keys", "-o", str(tmp_path / "k.json")],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert keys.returncode == 1 and "--hands-free" in keys.stderr, keys.stderr
    done = subprocess.run(
        [*argv, "-o", str(tmp_path / "p.json")],
        stdin=subprocess.DEVNULL,
        capture_output=True,
        text=True,
        env=env,
        timeout=120,
    )
    assert done.returncode == 0, done.stderr
    assert "hands-free" in done.stderr


def _lines(proc, n, timeout=60.0):
    """The first ``n`` lines on ``proc``'s stdout (a thread: the pipe is buffered)."""
    out = []

    def read():
        for _ in range(n):
            out.append(proc.stdout.readline().strip())

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    reader.join(timeout)
    assert len(out) == n, f"emulate rig printed {out!r} only"
    return out


def test_emulate_rig_prints_the_urls_record_takes(tmp_path):
    """Two lines, then a recording from them alone: one clock, tools found."""
    from handtool.alignment import align_session
    from handtool.recording import read_session

    env = {**os.environ, "HANDTOOL_PROGRESS": "0"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "handtool.cli", "emulate", "rig", "--seconds", "30"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )
    try:
        board, tracker = _lines(proc, 2)
        assert board.startswith("imu-board:///dev/"), board
        assert tracker.startswith("polaris:///dev/") and "tools=emulated" in tracker
        out = tmp_path / "s.mcap"
        argv = ["record", "--board", board, "--tracker", tracker]
        assert main([*argv, "--duration", "6", "-o", str(out)]) == 0
    finally:
        proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=20) == 0
    err = proc.stderr.read()
    assert "handtool record --board" in err and "Ctrl-C stops" in err
    session = read_session(out)
    assert {"imu", "polaris"} <= set(session.streams)
    with warnings.catch_warnings():  # 6 s is too short to be sure of the lag
        warnings.simplefilter("ignore", DataWarning)
        aligned = align_session(session, name="s")
    lag = aligned.lag  # but glove and tracker play one motion, in step
    assert lag.correlation > 0.9 and abs(lag.lag_s) < 0.05, aligned.report()
