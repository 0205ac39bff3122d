"""Session files: the MCAP format, reading back, recovery of damaged files.

Files are written with :func:`write_session` and :class:`SessionWriter`;
the Recorder's threads are tested in ``test_recording.py``.
"""

from __future__ import annotations

import functools
import json
import os
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from handtool.exceptions import RecordingError
from handtool.hand import default_hand_model
from handtool.recording import (
    SessionWriter,
    decode_message,
    read_session,
    write_session,
)
from handtool.recording._foxglove import GloveSkeleton
from handtool.recording._proto import StreamCodec
from handtool.timeseries import Stream
from recording_helpers import (
    assert_same_stream,
    compose,
    make_streams,
    validate_json,
)


@pytest.fixture(scope="module")
def streams() -> dict[str, Stream]:
    return make_streams(2.0)


@pytest.fixture(scope="module")
def written(tmp_path_factory, streams) -> Path:
    path = tmp_path_factory.mktemp("rec") / "session.mcap"
    write_session(path, streams, metadata={"extra": {"surgeon": "A"}}, view_rate=30.0)
    return path


# ----------------------------------------------------------- file format
def test_round_trip_keeps_every_sample_dtype_nan_and_unit(written, streams):
    rec = read_session(written)
    assert rec.report.complete and rec.report.has_summary
    assert rec.report.problems == []
    assert set(rec.streams) == {"imu", "hx711", "polaris"}
    for name, s in streams.items():
        assert_same_stream(rec.streams[name], s)
    pol = rec.streams["polaris"]
    assert np.isnan(pol["tool/quaternion"]).any()  # occlusion kept as NaN
    assert pol.units["wrist/translation"] == "mm"
    assert rec.streams["imu"].units["device_time_us"] == "us"
    assert rec.metadata["extra"] == {"surgeon": "A"}
    assert rec.hand_model == default_hand_model()


def _without_handtool(schema, channel, data):
    """Decode a message the way any MCAP tool does: from its schema alone."""
    if channel.message_encoding == "json":
        return json.loads(data)
    from google.protobuf import descriptor_pb2, descriptor_pool, message_factory

    pool = descriptor_pool.DescriptorPool()
    for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
        pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
    return cls.FromString(data)


def test_file_is_plain_mcap_with_typed_schemas_foxglove_understands(written):
    from mcap.reader import make_reader

    with open(written, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        schemas = {s.id: s for s in summary.schemas.values()}
        assert {"/imu", "/hx711", "/polaris", "/glove/tf"} <= set(topics)
        assert {"/polaris/wrist/pose", "/polaris/tool/pose", "/glove/bones"} <= set(
            topics
        )
        names = {schemas[c.schema_id].name for c in topics.values()}
        assert {
            "foxglove.FrameTransforms",
            "foxglove.PoseInFrame",
            "foxglove.SceneUpdate",
            "handtool.imu",
        } <= names
        for topic, c in topics.items():
            want = "json" if topic == "/glove/imus" else "protobuf"
            assert c.message_encoding == want, topic
            assert schemas[c.schema_id].encoding == (
                "jsonschema" if want == "json" else "protobuf"
            )
        seen: dict[str, int] = {}
        for schema, channel, message in reader.iter_messages():
            if seen.get(channel.topic, 0) >= 5:
                continue
            seen[channel.topic] = seen.get(channel.topic, 0) + 1
            msg = _without_handtool(schema, channel, message.data)
            if channel.message_encoding == "json":
                validate_json(msg, json.loads(schema.data))
            assert message.log_time == message.publish_time
            if channel.topic == "/imu":
                assert msg.counter == message.sequence
                assert len(msg.quaternion) == 48 and len(msg.valid) == 12
            if channel.topic == "/polaris/wrist/pose":
                t = msg.timestamp
                assert t.seconds * 10**9 + t.nanos == message.log_time
                assert msg.frame_id == "polaris"
    # the tool is missing during the occlusion: fewer tool poses than frames
    rec = read_session(written)
    counts = rec.report.messages_by_topic
    assert counts["/polaris/tool/pose"] == 60 - 6  # 30 Hz of the 60 Hz camera
    assert counts["/polaris/wrist/pose"] == 60
    assert 50 <= counts["/glove/tf"] <= 61  # 30 Hz skeleton from a 100 Hz IMU


def _as_dict(msg):
    schema = type(msg).get_schema()
    return decode_message(
        schema.name, schema.encoding, schema.data, "protobuf", msg.encode()
    )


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
        msg = _as_dict(sk.message(0, q, np.ones(12, bool), origin_m=(1.0, 2.0, 3.0)))
        tips.append(compose(msg["transforms"], "glove/ff_tip"))
    # straight: forearm 250 + MCP 85 + 45 + 25 + 20 mm along x, 20 mm radial
    np.testing.assert_allclose(tips[0], [1.0 + 0.425, 2.02, 3.0], atol=1e-9)
    # flexion is about +y: the finger (90 mm long) now points down, -z (palmar)
    np.testing.assert_allclose(tips[1], [1.0 + 0.335, 2.02, 3.0 - 0.09], atol=1e-9)
    # an invalid sensor drops its edges but keeps the rest
    q = np.tile([1.0, 0, 0, 0], (12, 1))
    valid = np.ones(12, bool)
    valid[7] = False
    msg = _as_dict(sk.message(0, q, valid, origin_m=(0, 0, 0)))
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
    i = int(np.flatnonzero(s.counter == 45)[0])
    needle = StreamCodec("hx711", {"counts": s["counts"][i]}).encode(
        45, {"counts": s["counts"][i]}
    )
    pos = raw.index(needle)
    raw[pos + len(needle) - 1] ^= 0x01  # a flipped bit breaks that chunk's CRC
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


# ------------------------------------------------- writer errors at start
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
    with pytest.raises(RecordingError, match="MiB a recording keeps free"):
        SessionWriter(tmp_path / "f.mcap", min_free_bytes=2**62).open()
    with pytest.raises(ValueError, match="compression='gzip'"):
        SessionWriter(tmp_path / "g.mcap", compression="gzip")


def test_read_only_folder_fails_at_start(tmp_path):
    if os.geteuid() == 0:
        pytest.skip("root writes into read-only folders")
    os.chmod(tmp_path, 0o500)
    try:
        with pytest.raises(RecordingError, match="permission denied"):
            SessionWriter(tmp_path / "r.mcap").open()
    finally:
        os.chmod(tmp_path, 0o700)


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
    assert_same_stream(back, s)
    assert back.units["v"] == "widgets" and back.meta["device"] == "dev"
