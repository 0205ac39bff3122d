"""The Recorder: its threads, metadata, logs, device errors and crash safety.

Its unit tests use a small in-process Device (``StreamPlayer``, in
``recording_helpers.py``) that replays Streams as frames; the session file
format and recovery are tested in ``test_recording_reader.py``, the
end-to-end tests with the real drivers and emulators in
``test_recording_e2e.py``.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import NonSeekingReader, SeekingReader, make_reader
from scipy.spatial.transform import Rotation

from handtool.exceptions import DeviceError, RecordingError
from handtool.recording import (
    Recorder,
    decode_message,
    read_session,
    recover_recording,
)
from handtool.timeseries import Stream
from recording_helpers import StreamPlayer, assert_same_stream, compose, make_streams

TESTS = Path(__file__).parent


@pytest.fixture(scope="module")
def streams() -> dict[str, Stream]:
    return make_streams(2.0)


# ------------------------------------------------------ errors at start
def test_full_disk_fails_at_start_with_a_clear_error():
    # /dev/full accepts open() and fails every write with ENOSPC
    rec = Recorder(StreamPlayer(make_streams(0.1)), "/dev/full")
    with pytest.raises(RecordingError, match="disk is full"):
        rec.start()
    assert not rec.devices["player"].is_open


# ------------------------------------------------------------- Recorder
def test_recorder_records_every_frame_with_metadata_and_logs(tmp_path, streams):
    board = StreamPlayer(
        {"imu": streams["imu"], "hx711": streams["hx711"]}, corrupt_every=50
    )
    cam = StreamPlayer({"polaris": streams["polaris"]}, speed=None)
    path = tmp_path / "r.mcap"
    seen = []
    with Recorder(
        {"board": board, "camera": cam},
        path,
        notes="suturing, surgeon A",
        metadata={"surgeon": "A", "task": "suturing"},
        calibrations={"jaw": {"offset": 12, "gain": [1.0, 0.5]}},
    ) as rec:
        deadline = time.monotonic() + 10
        total = sum(len(s) for s in streams.values())
        while sum(v.count for v in rec.status().streams.values()) < total:
            assert time.monotonic() < deadline, rec.status_line()
            time.sleep(0.02)
        seen.append(rec.status_line())
    final = rec.status()
    assert not final.running and "STOPPED" in str(final)
    assert "imu 200" in seen[0] and "polaris 120" in seen[0] and "corrupt" in seen[0]
    assert final.streams["imu"].count == 200
    assert not board.is_open and not cam.is_open  # the recorder opened them

    back = read_session(path)
    assert back.report.complete, back.report.problems
    for name, s in streams.items():
        got = back.streams[name]
        np.testing.assert_array_equal(got.counter, s.counter)  # every frame, in order
        for k in s.fields:
            assert got[k].dtype == s[k].dtype
            want = s[k]
            if want.dtype == np.float64:  # stored as float32 by default
                want = want.astype(np.float32).astype(np.float64)
            np.testing.assert_array_equal(got[k], want)
    # host_ns is the receipt time the driver stamped, not the original time
    dev_times = {(n, i): h for h, n, i in board.delivered + cam.delivered}
    np.testing.assert_array_equal(
        back.streams["imu"].host_ns, [dev_times[("imu", i)] for i in range(200)]
    )
    assert back.streams["imu"].meta["device"] == "board"
    assert back.notes == "suturing, surgeon A"
    assert back.metadata["handtool.user"] == {"surgeon": "A", "task": "suturing"}
    assert back.devices["camera"]["firmware"] == "fw 1.2.3"
    assert back.devices["camera"]["config"] == {"rate_hz": 100}
    assert back.devices["board"]["stats"]["corrupt"] == board.stats.corrupt > 0
    assert back.calibration("jaw") == {"offset": 12, "gain": [1.0, 0.5]}
    with pytest.raises(KeyError, match="'static_pose'.*'jaw'"):
        back.calibration("static_pose")
    # every corrupt record, with its bytes
    logged = back.corrupt["board"]
    assert len(logged) == board.stats.corrupt == 220 // 50
    assert [r.raw for r in logged] == [r.raw for r in board.corrupt_log]
    assert logged[0].reason == "test garbage"
    end = back.metadata["handtool.session_end"]
    assert json.loads(end["samples"]) == {"imu": 200, "hx711": 20, "polaris": 120}


def test_recorder_logs_device_errors_and_reconnects(tmp_path, streams):
    dev = StreamPlayer({"hx711": streams["hx711"]}, fail_at=5)
    path = tmp_path / "u.mcap"
    with Recorder(dev, path) as rec:
        deadline = time.monotonic() + 10
        while (
            rec.status().streams.get("hx711", None) is None
            or rec.status().streams["hx711"].count < 20
        ):
            assert time.monotonic() < deadline, rec.status_line()
            time.sleep(0.02)
    assert dev.stats.reconnects == 1
    back = read_session(path)
    assert len(back.streams["hx711"]) == 20
    messages = [m for _, _, m in back.logs["player"]]
    assert any("player unplugged" in m for m in messages)
    assert any(m.startswith("reconnected after") for m in messages)


def wait_for(rec, stream, n, timeout=10.0):
    """Wait until the recorder has counted ``n`` samples of ``stream``."""
    deadline = time.monotonic() + timeout
    while (
        rec.status().streams.get(stream) is None
        or rec.status().streams[stream].count < n
    ):
        assert time.monotonic() < deadline, rec.status_line()
        time.sleep(0.01)


def polaris_device(address, **options):
    from handtool.devices.polaris import Polaris, synthetic_rom

    tools = {"wrist": synthetic_rom("wrist"), "tool": synthetic_rom("tool")}
    fast = {"init_delay": 0, "comm_delay": 0.005}
    return Polaris(f"polaris+pyserial://{address}", tools=tools, **fast, **options)


def test_an_error_reply_is_logged_and_polling_goes_on(tmp_path):
    from handtool.devices.polaris import PolarisEmulator

    emu = PolarisEmulator(reset_delay=0.0)
    path = tmp_path / "f1.mcap"
    with emu.serve_pyserial() as address:
        dev = polaris_device(address)
        with Recorder(dev, path, foxglove=False) as rec:
            wait_for(rec, "polaris", 5)
            emu.inject_error("F1", command="BX")  # one poll answered ERRORF1
            before = rec.status().streams["polaris"].count
            wait_for(rec, "polaris", before + 10)
            status = rec.status()
    assert dev.stats.reconnects == 0  # the device was there all along
    assert status.devices["polaris"]["transient_errors"] == 1
    assert "errors 1" in str(status)
    back = read_session(path)
    logs = back.logs["polaris"]
    assert [level for _, level, m in logs if "F1" in m] == [3]
    assert not any("reconnect" in m for _, _, m in logs)
    counters = back.streams["polaris"].counter
    assert np.all(np.diff(counters) > 0)
    assert (
        json.loads(back.metadata["handtool.session_end"]["device_stats"])["polaris"][
            "transient_errors"
        ]
        == 1
    )


def test_errors_in_a_row_count_as_a_failure_and_reconnect(tmp_path):
    from handtool.devices.polaris import PolarisEmulator

    emu = PolarisEmulator(reset_delay=0.0)
    path = tmp_path / "f1s.mcap"
    with emu.serve_pyserial() as address:
        dev = polaris_device(address)
        with Recorder(dev, path, foxglove=False, max_transient_errors=2) as rec:
            wait_for(rec, "polaris", 5)
            emu.inject_error("F1", command="BX", n=3)
            deadline = time.monotonic() + 10
            while dev.stats.reconnects < 1:
                assert time.monotonic() < deadline, rec.status_line()
                time.sleep(0.01)
            before = rec.status().streams["polaris"].count
            wait_for(rec, "polaris", before + 3)  # recording goes on after it
            status = rec.status()
    assert dev.stats.reconnects == 1
    assert status.devices["polaris"]["transient_errors"] == 2
    messages = [m for _, _, m in read_session(path).logs["polaris"]]
    assert sum("polling goes on" in m for m in messages) == 2
    assert any(m.startswith("device error: NDI error F1") for m in messages)
    assert any(m.startswith("reconnected after") for m in messages)
    with pytest.raises(ValueError, match="max_transient_errors=-1"):
        Recorder(dev, tmp_path / "x.mcap", max_transient_errors=-1)


class Chatty(StreamPlayer):
    """Rejects some input while opening and while closing, as real lines do."""

    def _connect(self) -> None:
        super()._connect()
        self._record_corrupt(b"\x00noise at open", "line noise while opening")

    def _disconnect(self) -> None:
        self._record_corrupt(b'{"SC":[12', "line cut by close")


def test_corrupt_input_while_opening_and_closing_is_recorded(tmp_path, streams):
    dev = Chatty({"hx711": streams["hx711"]})
    path = tmp_path / "chatty.mcap"
    with Recorder(dev, path) as rec:
        wait_for(rec, "hx711", len(streams["hx711"]))
    assert not dev.is_open and dev.stats.corrupt == 2
    back = read_session(path)
    assert back.report.complete
    assert [r.reason for r in back.corrupt["player"]] == [
        "line noise while opening",
        "line cut by close",
    ]
    assert [r.raw for r in back.corrupt["player"]] == [r.raw for r in dev.corrupt_log]


class Holding(StreamPlayer):
    """Receives its frames in one burst and hands them out slowly, as a driver
    that parsed a whole chunk holds the frames it has not returned yet."""

    def __init__(self, streams):
        super().__init__(streams)
        self.held: list = []

    def _read_frame(self, timeout):
        if not self.held and self._i < len(self.rows):
            receive = super()._read_frame
            self.held = [receive(0.0) for _ in range(len(self.rows))]
        if not self.held:
            time.sleep(min(timeout or 0.0, 0.01))
            return None
        time.sleep(0.002)
        return self.held.pop(0)


def test_frames_a_device_holds_at_stop_are_recorded(tmp_path, streams):
    hx = streams["hx711"]
    dev = Holding({"hx711": hx})
    path = tmp_path / "held.mcap"
    with Recorder(dev, path) as rec:
        wait_for(rec, "hx711", 1)  # stop while the device still holds most
    assert dev.held == [] and not dev.is_open
    np.testing.assert_array_equal(
        read_session(path).streams["hx711"].counter, hx.counter
    )


def test_device_that_cannot_open_deletes_the_file_and_closes_the_others(
    tmp_path, streams
):
    class Broken(StreamPlayer):
        def _connect(self) -> None:
            raise DeviceError("no such port '/dev/ttyX'")

    good = StreamPlayer({"hx711": streams["hx711"]})
    path = tmp_path / "b.mcap"
    rec = Recorder({"good": good, "bad": Broken({})}, path)
    with pytest.raises(DeviceError, match="ttyX"):
        rec.start()
    assert not good.is_open
    assert not path.exists()  # nothing was recorded; the retry is not blocked
    with Recorder({"good": StreamPlayer({"hx711": streams["hx711"]})}, path):
        pass
    assert read_session(path).report.complete


def test_recorder_arguments_are_checked(tmp_path):
    with pytest.raises(TypeError, match="not a handtool.devices.Device"):
        Recorder(["imu-board:///dev/ttyACM0"], tmp_path / "x.mcap")
    rec = Recorder(StreamPlayer({}), tmp_path / "y.mcap")
    with pytest.raises(RecordingError, match="never started"):
        rec.stop()


# ---------------------------------------------------------- crash safety
_CHILD = """
import signal, sys, time
sys.path.insert(0, {tests!r})
from recording_helpers import StreamPlayer, make_streams
from handtool.recording import Recorder
{setup}
dev = StreamPlayer(make_streams(30.0), speed=1.0)
# fsync=False: a killed process keeps what it wrote in the page cache, and a
# busy disk's slow fsync would only delay the flushes this test counts on.
rec = Recorder({{"glove": dev}}, {path!r}, flush_interval=0.5, fsync=False)
rec.start()
print("started", flush=True)
{body}
"""


def _child(tmp_path: Path, path: Path, body: str, setup: str = "") -> subprocess.Popen:
    code = _CHILD.format(
        tests=str(TESTS), path=str(path), body=textwrap.dedent(body), setup=setup
    )
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    return subprocess.Popen(
        [sys.executable, "-c", code],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def test_sigkill_loses_at_most_the_last_second(tmp_path):
    path = tmp_path / "killed.mcap"
    proc = _child(tmp_path, path, "time.sleep(60)")
    try:
        assert proc.stdout.readline().strip() == "started", proc.stderr.read()
        time.sleep(2.5)
        t_kill = time.monotonic_ns()  # CLOCK_MONOTONIC is shared by processes
        proc.send_signal(signal.SIGKILL)
        proc.wait(10)
    finally:
        proc.kill()
    rec = read_session(path)
    assert not rec.report.complete and "no footer" in " ".join(rec.report.problems)
    for name, rate in (("imu", 100), ("polaris", 60), ("hx711", 10)):
        s = rec.streams[name]
        # nothing missing in the middle: the counters are one unbroken run
        np.testing.assert_array_equal(np.diff(s.counter), 1)
        assert s.host_ns[-1] >= t_kill - 1_000_000_000 - 2 * 1e9 / rate, name
        assert len(s) >= 1.4 * rate
    assert rec.devices["glove"]["firmware"] == "fw 1.2.3"  # metadata written at start
    # mcap's own readers need the repaired copy: summary, chunk index, footer
    assert rec.report.needs_recovery
    fixed = recover_recording(path, tmp_path / "fixed.mcap")
    assert fixed.messages == rec.report.messages and fixed.lost_messages == 0
    assert fixed.last_ns >= t_kill - 1_000_000_000
    with open(tmp_path / "fixed.mcap", "rb") as f:
        summary = SeekingReader(f).get_summary()
        assert summary.chunk_indexes
        assert summary.statistics.message_count == fixed.messages
    for reader in (make_reader, SeekingReader, NonSeekingReader):
        with open(tmp_path / "fixed.mcap", "rb") as f:
            assert sum(1 for _ in reader(f).iter_messages()) == fixed.messages
    back = read_session(tmp_path / "fixed.mcap")
    assert not back.report.needs_recovery
    for name, s in rec.streams.items():
        assert_same_stream(back.streams[name], s)


def test_disk_filling_mid_session_stops_with_a_clear_error(tmp_path):
    path = tmp_path / "full.mcap"
    setup = (
        "import resource\n"
        "signal.signal(signal.SIGXFSZ, signal.SIG_IGN)\n"
        "resource.setrlimit(resource.RLIMIT_FSIZE, (60_000, 60_000))\n"
    )
    body = """
    from handtool.exceptions import RecordingError
    while rec.is_recording:
        time.sleep(0.05)
    try:
        rec.stop()
    except RecordingError as err:
        print("ERR", err, flush=True)
    """
    proc = _child(tmp_path, path, body, setup)
    out, err = proc.communicate(timeout=60)
    assert "ERR the recording" in out and "failed" in out, (out, err)
    rec = read_session(path)
    assert len(rec.streams["imu"]) > 10
    np.testing.assert_array_equal(np.diff(rec.streams["imu"].counter), 1)


@pytest.mark.parametrize("order", ["model", "reversed", "reversed, as a dict"])
def test_static_pose_calibration_straightens_the_skeleton(tmp_path, order):
    from mcap.reader import make_reader

    from handtool.calibration import fit_static_pose
    from handtool.hand import default_hand_model

    # sensors strapped on at random angles, the hand held in the static pose
    mount = Rotation.random(12, random_state=3).as_quat(scalar_first=True)
    frames = np.repeat(mount[None], 30, axis=0)
    names = list(default_hand_model().sensor_names)
    if order == "model":
        pose = fit_static_pose(frames)
    else:  # captured in another sensor order: matched to the model by name
        pose = fit_static_pose(frames[:, ::-1], sensor_names=names[::-1])
        names = names[::-1]
        if order.endswith("dict"):
            pose = pose.to_dict()
    imu = Stream(
        name="imu",
        host_ns=np.arange(30) * 40_000_000,
        counter=np.arange(30),
        fields={"quaternion": frames, "valid": np.ones((30, 12), bool)},
    )
    path = tmp_path / "pose.mcap"
    with Recorder(
        StreamPlayer({"imu": imu}),
        path,
        calibrations={"static_pose": pose},
        view_rate=30.0,
    ) as rec:
        wait_for(rec, "imu", 30)
    with open(path, "rb") as f:
        msgs = [
            decode_message(s.name, s.encoding, s.data, c.message_encoding, m.data)
            for s, c, m in make_reader(f).iter_messages(topics=["/glove/tf"])
        ]
    assert msgs
    for finger in ("ff", "mf", "th"):
        tip = compose(msgs[-1]["transforms"], f"glove/{finger}_tip")
        if finger == "ff":  # a straight finger
            np.testing.assert_allclose(tip, [0.425, 0.02, 0.0], atol=1e-6)
        assert abs(tip[2]) < 0.02, finger  # every finger in the plane of the hand
    assert read_session(path).calibration("static_pose")["sensor_names"] == names
