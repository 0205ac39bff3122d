"""Recording: MCAP writing, reading, recovery, and the Recorder's threads.

The Recorder's unit tests use a small in-process Device (``StreamPlayer``)
that replays Streams as frames; the end-to-end tests with the real drivers
and emulators are in ``test_recording_e2e.py``.
"""

from __future__ import annotations

import functools
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from handtool.devices import Device, DeviceInfo, Frame
from handtool.exceptions import DeviceError, RecordingError
from handtool.hand import default_hand_model
from handtool.recording import (
    Recorder,
    SessionWriter,
    read_session,
    write_session,
)
from handtool.recording._foxglove import GloveSkeleton
from handtool.timeseries import Stream

TESTS = Path(__file__).parent


# --------------------------------------------------------------- test data
def make_streams(duration_s: float = 2.0, seed: int = 0) -> dict[str, Stream]:
    """Glove (IMU + HX711) and Polaris streams with gaps and missing tools."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * 100)
    t = np.arange(n) / 100.0
    rv = 0.4 * np.sin(
        2 * np.pi * 0.5 * t[:, None, None] + rng.uniform(0, 6, (1, 12, 3))
    )
    q = Rotation.from_rotvec(rv.reshape(-1, 3)).as_quat(scalar_first=True)
    q = (np.round(q.reshape(n, 12, 4) * 2**14) / 2**14).astype(np.float64)
    valid = np.ones((n, 12), bool)
    valid[n // 2 : n // 2 + 5, 7] = False
    imu = Stream(
        name="imu",
        host_ns=(t * 1e9).astype(np.int64) + 5_000_000,
        counter=np.arange(n),
        fields={
            "quaternion": q,
            "calibration": np.full((n, 12, 4), 3, np.uint8),
            "valid": valid,
            "device_time_us": np.arange(n, dtype=np.int64) * 10_000 + 123,
        },
    )
    m = int(duration_s * 10)
    hx = Stream(
        name="hx711",
        host_ns=(np.arange(m) * 1e8).astype(np.int64) + 7_000_000,
        counter=np.arange(m) + 40,
        fields={"counts": rng.integers(-(2**23), 2**23, m).astype(np.int32)},
    )
    k = int(duration_s * 60)
    tp = np.arange(k) / 60.0
    fields: dict[str, Any] = {}
    for i, tool in enumerate(("wrist", "tool")):
        qq = Rotation.from_rotvec(np.c_[0.2 * np.sin(tp + i), 0.1 * tp, 0 * tp])
        trans = np.c_[10 * tp, 5 * tp + i, -1500 + 0 * tp]
        quat = qq.as_quat(scalar_first=True)
        err = np.full(k, 0.2)
        status = np.full(k, 0x31, np.uint32)
        if tool == "tool":  # an occlusion
            gap = slice(k // 3, k // 3 + 12)
            quat[gap] = np.nan
            trans[gap] = np.nan
            err[gap] = np.nan
            status[gap] = 0x11
        fields[f"{tool}/quaternion"] = quat
        fields[f"{tool}/translation"] = trans
        fields[f"{tool}/error"] = err
        fields[f"{tool}/status"] = status
    pol = Stream(
        name="polaris",
        host_ns=(tp * 1e9).astype(np.int64) + 9_000_000,
        counter=np.arange(k) + 1000,
        fields=fields,
    )
    return {"imu": imu, "hx711": hx, "polaris": pol}


@dataclass(frozen=True, slots=True)
class PlayerFrame(Frame):
    records: dict[str, tuple[int, dict[str, Any]]] = field(default_factory=dict)

    def stream_records(self) -> dict[str, tuple[int, dict[str, Any]]]:
        return self.records


class StreamPlayer(Device):
    """Test-only device: replays streams as frames, in time order.

    ``speed`` scales the original timing (``None``: as fast as read);
    ``corrupt_every`` logs a corrupt record every n frames; ``fail_at``
    raises DeviceError once at that frame, as an unplugged cable does.
    """

    plugin = "player"

    def __init__(
        self,
        streams: dict[str, Stream],
        *,
        speed: float | None = None,
        corrupt_every: int = 0,
        fail_at: int | None = None,
        loop: bool = False,
    ) -> None:
        super().__init__("player://test")
        rows = []
        for name, s in streams.items():
            rows += [(int(s.host_ns[i]), name, i) for i in range(len(s))]
        rows.sort()
        self.rows, self.streams = rows, streams
        self.speed, self.corrupt_every, self.fail_at, self.loop = (
            speed,
            corrupt_every,
            fail_at,
            loop,
        )
        self.delivered: list[tuple[int, str, int]] = []  # (host_ns, stream, i)
        self._i = 0
        self._t0 = 0

    def info(self) -> DeviceInfo:
        return DeviceInfo("player", "player://test", "fw 1.2.3", {"rate_hz": 100})

    def _connect(self) -> None:
        self._t0 = time.monotonic_ns()

    def _disconnect(self) -> None:
        pass

    def _read_frame(self, timeout: float | None) -> Frame | None:
        if self._i >= len(self.rows):
            if not self.loop:
                time.sleep(min(timeout or 0.0, 0.01))
                return None
            self._i = 0
        if self.fail_at is not None and len(self.delivered) == self.fail_at:
            self.fail_at = None
            raise DeviceError("player unplugged")
        t, name, i = self.rows[self._i]
        if self.speed is not None:
            due = self._t0 + (t - self.rows[0][0]) / self.speed
            wait = (due - time.monotonic_ns()) / 1e9
            if wait > (timeout or 0.0):
                time.sleep(timeout or 0.0)
                return None
            if wait > 0:
                time.sleep(wait)
        self._i += 1
        s = self.streams[name]
        host = time.monotonic_ns()
        self.delivered.append((host, name, i))
        if self.corrupt_every and len(self.delivered) % self.corrupt_every == 0:
            self._record_corrupt(b"\x00garbage" + bytes([i % 256]), "test garbage")
        fields = {k: v[i] for k, v in s.fields.items()}
        return PlayerFrame(host, int(s.counter[i]), {name: (int(s.counter[i]), fields)})


def _assert_same_stream(a: Stream, b: Stream) -> None:
    assert len(a) == len(b)
    np.testing.assert_array_equal(a.host_ns, b.host_ns)
    np.testing.assert_array_equal(a.counter, b.counter)
    assert set(a.fields) == set(b.fields)
    for k in a.fields:
        assert a[k].dtype == b[k].dtype, k
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def _validate(value: Any, schema: dict[str, Any], where: str = "$") -> None:
    """Tiny JSON Schema check: types, required keys, array lengths."""
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else types
        ok = {
            "object": isinstance(value, dict),
            "array": isinstance(value, list),
            "string": isinstance(value, str),
            "integer": isinstance(value, int) and not isinstance(value, bool),
            "number": isinstance(value, int | float) and not isinstance(value, bool),
            "boolean": isinstance(value, bool),
            "null": value is None,
        }
        assert any(ok[t] for t in types), f"{where}: {value!r} is not {types}"
    if isinstance(value, dict):
        for key in schema.get("required", []):
            assert key in value, f"{where}: missing {key!r}"
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                _validate(value[key], sub, f"{where}.{key}")
    if isinstance(value, list) and "items" in schema:
        if "minItems" in schema:
            assert schema["minItems"] <= len(value) <= schema["maxItems"], where
        for i, item in enumerate(value):
            _validate(item, schema["items"], f"{where}[{i}]")


@pytest.fixture(scope="module")
def streams() -> dict[str, Stream]:
    return make_streams(2.0)


@pytest.fixture(scope="module")
def written(tmp_path_factory, streams) -> Path:
    path = tmp_path_factory.mktemp("rec") / "session.mcap"
    write_session(path, streams, metadata={"extra": {"surgeon": "A"}})
    return path


# ----------------------------------------------------------- file format
def test_round_trip_keeps_every_sample_dtype_nan_and_unit(written, streams):
    rec = read_session(written)
    assert rec.report.complete and rec.report.has_summary
    assert rec.report.problems == []
    assert set(rec.streams) == {"imu", "hx711", "polaris"}
    for name, s in streams.items():
        _assert_same_stream(rec.streams[name], s)
    pol = rec.streams["polaris"]
    assert np.isnan(pol["tool/quaternion"]).any()  # occlusion kept as NaN
    assert pol.units["wrist/translation"] == "mm"
    assert rec.streams["imu"].units["device_time_us"] == "us"
    assert rec.metadata["extra"] == {"surgeon": "A"}
    assert rec.hand_model == default_hand_model()


def test_file_is_plain_mcap_with_json_schemas_foxglove_understands(written):
    from mcap.reader import make_reader

    with open(written, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        schemas = {s.id: s for s in summary.schemas.values()}
        assert {"/imu", "/hx711", "/polaris", "/glove/tf", "/polaris/tf"} <= set(topics)
        assert {"/polaris/wrist/pose", "/polaris/tool/pose"} <= set(topics)
        names = {schemas[c.schema_id].name for c in topics.values()}
        assert {"foxglove.FrameTransforms", "foxglove.PoseInFrame"} <= names
        for c in topics.values():
            assert c.message_encoding == "json"
            assert schemas[c.schema_id].encoding == "jsonschema"
        seen: dict[str, int] = {}
        for schema, channel, message in reader.iter_messages():
            if seen.get(channel.topic, 0) >= 5:
                continue
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            _validate(json.loads(message.data), json.loads(schema.data))
            assert message.log_time == message.publish_time
    # the tool is missing during the occlusion: fewer tool poses than frames
    rec = read_session(written)
    counts = rec.report.messages_by_topic
    assert counts["/polaris/tool/pose"] == 120 - 12
    assert counts["/polaris/wrist/pose"] == 120
    assert 50 <= counts["/glove/tf"] <= 61  # 30 Hz skeleton from a 100 Hz IMU


def _compose(transforms: list[dict[str, Any]], frame: str) -> np.ndarray:
    """Position of ``frame``'s origin in ``world`` from FrameTransforms."""
    by_child = {t["child_frame_id"]: t for t in transforms}
    point = np.zeros(3)
    while frame != "world":
        t = by_child[frame]
        r = t["rotation"]
        rot = Rotation.from_quat([r["x"], r["y"], r["z"], r["w"]])
        tr = t["translation"]
        point = rot.apply(point) + np.array([tr["x"], tr["y"], tr["z"]])
        frame = t["parent_frame_id"]
    return point


def test_skeleton_follows_forward_kinematics():
    model = default_hand_model()
    sk = GloveSkeleton(model)
    straight = np.zeros((1, 15))
    bent = straight.copy()
    bent[0, model.joint_names.index("ff_j3")] = 90.0  # index MCP flexion
    tips = []
    for angles in (straight, bent):
        rots = model.segment_rotations(angles)
        q = np.array([r.as_quat(scalar_first=True)[0] for r in rots])
        msg = sk.message(0, q, np.ones(12, bool), origin_m=(1.0, 2.0, 3.0))
        tips.append(_compose(msg["transforms"], "glove/ff_tip"))
    # straight: forearm 250 + MCP 85 + 45 + 25 + 20 mm along x, 20 mm radial
    np.testing.assert_allclose(tips[0], [1.0 + 0.425, 2.02, 3.0], atol=1e-9)
    # flexion is about +y: the finger (90 mm long) now points down, -z (palmar)
    np.testing.assert_allclose(tips[1], [1.0 + 0.335, 2.02, 3.0 - 0.09], atol=1e-9)
    # an invalid sensor drops its edges but keeps the rest
    q = np.tile([1.0, 0, 0, 0], (12, 1))
    valid = np.ones(12, bool)
    valid[7] = False
    msg = sk.message(0, q, valid, origin_m=(0, 0, 0))
    children = {t["child_frame_id"] for t in msg["transforms"]}
    assert "glove/ff_middle" not in children and "glove/ff_distal" not in children
    assert "glove/mf_distal" in children
    valid[0] = False
    assert sk.message(0, q, valid, origin_m=(0, 0, 0)) is None


def test_truncated_file_reads_back_a_prefix(tmp_path, streams):
    path = tmp_path / "t.mcap"
    w = SessionWriter(path, flush_interval=1e-9, foxglove=False, fsync=False).open()
    s = streams["imu"]
    for i in range(len(s)):
        w.write_sample(
            "imu",
            int(s.host_ns[i]),
            int(s.counter[i]),
            {"quaternion": s["quaternion"][i]},
        )
        if i % 10 == 9:
            w.flush()
    w.close()
    data = path.read_bytes()
    previous = -1
    for cut in np.linspace(100, len(data) - 1, 25).astype(int):
        part = tmp_path / f"cut{cut}.mcap"
        part.write_bytes(data[:cut])
        rec = read_session(part)
        assert not rec.report.complete
        got = rec.streams.get("imu")
        n = 0 if got is None else len(got)
        if n:
            np.testing.assert_array_equal(got.counter, s.counter[:n])
            np.testing.assert_array_equal(got["quaternion"], s["quaternion"][:n])
        assert n >= previous  # a longer file never recovers less
        previous = n
        assert "footer" in " ".join(rec.report.problems)
        assert "UNFINISHED" in str(rec.report)
        with pytest.raises(RecordingError, match="UNFINISHED"):
            read_session(part, strict=True)
    assert previous >= len(s) - 10  # all but the last, unflushed chunk


@functools.cache
def _small_file() -> bytes:
    import tempfile

    base = make_streams(0.3)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "d.mcap"
        streams = {"glove": base["hx711"], "cam": base["polaris"]}
        write_session(path, streams, foxglove=False, fsync=False)
        return path.read_bytes()


@given(
    edits=st.lists(st.tuples(st.floats(0, 1), st.integers(0, 255)), max_size=4),
    cut=st.floats(0, 1),
)
def test_damaged_bytes_never_crash_the_reader(tmp_path_factory, edits, cut):
    raw = bytearray(_small_file())
    for where, value in edits:
        raw[8 + int(where * (len(raw) - 9))] = value
    path = tmp_path_factory.mktemp("dmg") / "d.mcap"
    path.write_bytes(bytes(raw[: 9 + int(cut * (len(raw) - 9))]))
    try:
        rec = read_session(path)
    except RecordingError:
        return
    for s in rec.streams.values():
        assert len(s.host_ns) == len(s.counter)
    if not edits:  # a clean cut recovers a prefix of the samples
        full = make_streams(0.3)["hx711"]
        got = rec.streams.get("hx711")
        if got is not None:
            np.testing.assert_array_equal(got.counter, full.counter[: len(got)])


def test_damaged_chunk_is_skipped_and_counted(tmp_path, streams):
    path = tmp_path / "c.mcap"
    w = SessionWriter(path, foxglove=False, fsync=False, compression="none").open()
    s = streams["hx711"]
    for i in range(len(s)):
        w.write_sample(
            "hx711", int(s.host_ns[i]), int(s.counter[i]), {"counts": s["counts"][i]}
        )
        w.flush()
    w.close()
    raw = bytearray(path.read_bytes())
    needle = b'"counter":45'
    pos = raw.index(needle)
    raw[pos + len(needle) - 1] = ord("7")  # a flipped digit breaks that chunk's CRC
    path.write_bytes(bytes(raw))
    rec = read_session(path)
    assert rec.report.bad_chunks == 1
    assert len(rec.streams["hx711"]) == len(s) - 1
    assert 45 not in rec.streams["hx711"].counter
    assert "damaged" in " ".join(rec.report.problems)


def test_not_a_recording(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"hello world, not mcap")
    with pytest.raises(RecordingError, match="not an MCAP file"):
        read_session(bad)
    with pytest.raises(RecordingError, match="no recording at"):
        read_session(tmp_path / "missing.mcap")


# ------------------------------------------------------ errors at start
def test_unwritable_paths_fail_at_start(tmp_path):
    with pytest.raises(RecordingError, match="does not exist"):
        SessionWriter(tmp_path / "no" / "such" / "dir.mcap").open()
    with pytest.raises(RecordingError, match="is a folder"):
        SessionWriter(tmp_path).open()
    existing = tmp_path / "e.mcap"
    existing.write_bytes(b"precious")
    with pytest.raises(RecordingError, match="overwrite=True"):
        SessionWriter(existing).open()
    assert existing.read_bytes() == b"precious"
    with pytest.raises(RecordingError, match="min_free_bytes"):
        SessionWriter(tmp_path / "f.mcap", min_free_bytes=2**62).open()
    with pytest.raises(ValueError, match="compression='gzip'"):
        SessionWriter(tmp_path / "g.mcap", compression="gzip")


def test_full_disk_fails_at_start_with_a_clear_error():
    # /dev/full accepts open() and fails every write with ENOSPC
    rec = Recorder(StreamPlayer(make_streams(0.1)), "/dev/full")
    with pytest.raises(RecordingError, match="disk is full"):
        rec.start()
    assert not rec.devices["player"].is_open


def test_read_only_folder_fails_at_start(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders")
    os.chmod(tmp_path, 0o500)
    try:
        with pytest.raises(RecordingError, match="permission denied"):
            SessionWriter(tmp_path / "r.mcap").open()
    finally:
        os.chmod(tmp_path, 0o700)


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
            np.testing.assert_array_equal(got[k], s[k])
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
    assert "reconnected" in messages


def test_device_that_cannot_open_closes_the_file_and_the_others(tmp_path, streams):
    class Broken(StreamPlayer):
        def _connect(self) -> None:
            raise DeviceError("no such port '/dev/ttyX'")

    good = StreamPlayer({"hx711": streams["hx711"]})
    path = tmp_path / "b.mcap"
    rec = Recorder({"good": good, "bad": Broken({})}, path)
    with pytest.raises(DeviceError, match="ttyX"):
        rec.start()
    assert not good.is_open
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
from test_recording import StreamPlayer, make_streams
from handtool.recording import Recorder
{setup}
dev = StreamPlayer(make_streams(30.0), speed=1.0)
rec = Recorder({{"glove": dev}}, {path!r}, flush_interval=0.5)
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


def test_static_pose_calibration_straightens_the_skeleton(tmp_path):
    from mcap.reader import make_reader

    from handtool.calibration import fit_static_pose

    # sensors strapped on at random angles, the hand held in the static pose
    mount = Rotation.random(12, random_state=3).as_quat(scalar_first=True)
    frames = np.repeat(mount[None], 30, axis=0)
    pose = fit_static_pose(frames)
    imu = Stream(
        name="imu",
        host_ns=np.arange(30) * 40_000_000,
        counter=np.arange(30),
        fields={"quaternion": frames, "valid": np.ones((30, 12), bool)},
    )
    path = tmp_path / "pose.mcap"
    with Recorder(
        StreamPlayer({"imu": imu}), path, calibrations={"static_pose": pose}
    ) as rec:
        deadline = time.monotonic() + 10
        while (
            rec.status().streams.get("imu") is None
            or rec.status().streams["imu"].count < 30
        ):
            assert time.monotonic() < deadline
            time.sleep(0.02)
    with open(path, "rb") as f:
        msgs = [
            json.loads(m.data)
            for _, c, m in make_reader(f).iter_messages(topics=["/glove/tf"])
        ]
    assert msgs
    tip = _compose(msgs[-1]["transforms"], "glove/ff_tip")
    np.testing.assert_allclose(tip, [0.425, 0.02, 0.0], atol=1e-6)  # a straight finger
    assert read_session(path).calibration("static_pose")["sensor_names"][1] == "hand"


@given(
    n=st.integers(1, 6),
    width=st.integers(1, 3),
    kind=st.sampled_from(["f8", "f4", "i8", "i4", "u1", "u4", "bool"]),
    nan_at=st.lists(st.integers(0, 17), max_size=4),
    seed=st.integers(0, 2**16),
)
def test_any_sample_round_trips_exactly(tmp_path_factory, n, width, kind, nan_at, seed):
    rng = np.random.default_rng(seed)
    if kind == "bool":
        values = rng.random((n, width)) < 0.5
    elif kind.startswith("f"):
        values = (rng.normal(size=(n, width)) * 10.0 ** rng.integers(-8, 8)).astype(
            kind
        )
        flat = values.reshape(-1)
        for k in nan_at:
            flat[k % flat.size] = np.nan
    else:
        info = np.iinfo(kind)
        values = rng.integers(
            info.min, info.max, size=(n, width), endpoint=True, dtype=kind
        )
    s = Stream(
        name="custom",
        host_ns=np.sort(rng.integers(0, 2**62, n)),
        counter=rng.integers(-(2**40), 2**40, n),
        fields={"v": values, "scalar": values[:, 0]},
        units={"v": "widgets"},
    )
    path = tmp_path_factory.mktemp("rt") / "r.mcap"
    write_session(path, {"dev": s}, foxglove=False, fsync=False)
    back = read_session(path).streams["custom"]
    _assert_same_stream(back, s)
    assert back.units["v"] == "widgets" and back.meta["device"] == "dev"
