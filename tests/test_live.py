"""The live view, through a real Foxglove WebSocket protocol client.

``handtool record --live 0`` runs in a subprocess on ``handtool emulate rig``; a
``websockets`` client speaks the Foxglove protocol to it (the subprotocol
the SDK's server offers), reads the advertised channels and schemas,
subscribes, decodes the messages with the schemas it was sent, and checks
them against the file the same command recorded: the same messages with the
same log times, and values that match the recorded device frames.
"""

from __future__ import annotations

import base64
import json
import os
import re
import signal
import struct
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader

from handtool._quaternion import qmul
from handtool.recording import LiveView, is_loopback, read_session

websockets_sync = pytest.importorskip("websockets.sync.client")

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]
DEVICE_TOPICS = ("/imu", "/hx711", "/polaris", "/stats")
WANTED = (
    *DEVICE_TOPICS,
    "/glove/tf",
    "/glove/bones",
    "/glove/imus",
    "/polaris/wrist/pose",
    "/polaris/tool/pose",
    "/jaw",
)


class FoxgloveClient:
    """A minimal Foxglove WebSocket protocol client (the parts a viewer uses)."""

    def __init__(self, url: str, wanted: tuple[str, ...] = WANTED) -> None:
        self.wanted = wanted
        self.ws = websockets_sync.connect(
            url, subprotocols=SUBPROTOCOLS, open_timeout=30
        ).__enter__()
        self.server_info: dict[str, Any] = {}
        self.channels: dict[int, dict[str, Any]] = {}
        self.subscriptions: dict[int, int] = {}  # subscription id -> channel id
        self.messages: list[tuple[str, int, bytes]] = []  # topic, log time, payload
        self._retries: dict[int, tuple[int, float]] = {}  # channel -> (tries, when)

    def _retry_due(self) -> None:
        now = time.monotonic()
        for cid, (tries, when) in list(self._retries.items()):
            if when <= now:
                self._retries[cid] = (tries, float("inf"))
                subs = [
                    {"id": sid, "channelId": c}
                    for sid, c in self.subscriptions.items()
                    if c == cid
                ]
                self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def _on_text(self, text: str) -> None:
        msg = json.loads(text)
        if msg["op"] == "serverInfo":
            self.server_info = msg
        elif msg["op"] == "status" and "Unknown channel ID" in msg["message"]:
            # foxglove-sdk (0.30) sends a channel's advertise before it
            # registers the channel for that client's subscriptions, so a
            # quick client can subscribe too early. Only channels created
            # while a client is connected are affected, and handtool makes
            # channels at a stream's first sample (their schemas come from
            # it): ask again a little later.
            cid = int(msg["message"].rsplit(":", 1)[1])
            tries = self._retries.get(cid, (0, 0.0))[0]
            if tries < 50:
                self._retries[cid] = (tries + 1, time.monotonic() + 0.05)
        elif msg["op"] == "advertise":
            new = []
            for ch in msg["channels"]:
                self.channels[ch["id"]] = ch
                if ch["topic"] in self.wanted:
                    new.append(ch["id"])
            if new:
                subs = []
                for cid in new:
                    sid = len(self.subscriptions) + 1
                    self.subscriptions[sid] = cid
                    subs.append({"id": sid, "channelId": cid})
                self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def _on_binary(self, data: bytes) -> None:
        assert data[0] == 0x01, data[:1]  # MESSAGE_DATA
        sid, log_time = struct.unpack_from("<IQ", data, 1)
        topic = self.channels[self.subscriptions[sid]]["topic"]
        self.messages.append((topic, log_time, data[13:]))

    def run(self, until: Any, timeout: float) -> None:
        """Handle what the server sends until ``until(self)`` or the server leaves."""
        deadline = time.monotonic() + timeout
        while not until(self) and time.monotonic() < deadline:
            try:
                data = self.ws.recv(timeout=max(0.1, deadline - time.monotonic()))
            except TimeoutError:
                break
            except Exception:  # the recording ended and the server closed
                break
            if isinstance(data, str):
                self._on_text(data)
            else:
                self._on_binary(data)
            self._retry_due()

    def decoder(self, topic: str) -> Any:
        ch = next(c for c in self.channels.values() if c["topic"] == topic)
        if ch["encoding"] == "json":
            return json.loads
        assert ch["schemaEncoding"] == "protobuf"
        fds = descriptor_pb2.FileDescriptorSet.FromString(
            base64.b64decode(ch["schema"])
        )
        pool = descriptor_pool.DescriptorPool()
        for fd in fds.file:
            pool.Add(fd)
        cls = message_factory.GetMessageClass(
            pool.FindMessageTypeByName(ch["schemaName"])
        )
        return cls.FromString

    def close(self) -> None:
        self.ws.close()


def _jaw_file(tmp_path: Path) -> Path:
    from handtool.calibration import fit_jaw_calibration

    counts = [-20_000, -10_000, 0, 10_000, 20_000, 30_000]
    angles = [0.0, 6.0, 12.0, 18.0, 24.0, 30.0]
    return fit_jaw_calibration(counts, angles).save(tmp_path / "jaw.json")


def _first_lines(proc: subprocess.Popen, n: int, timeout: float = 60.0) -> list[str]:
    out: list[str] = []
    reader = threading.Thread(
        target=lambda: out.extend(proc.stdout.readline().strip() for _ in range(n)),
        daemon=True,
    )
    reader.start()
    reader.join(timeout)
    assert len(out) == n, f"emulate rig printed {out!r} only"
    return out


@pytest.fixture(scope="module")
def live_session(tmp_path_factory):
    """(client, recorded file, url) of ``record --live 0`` on ``emulate rig``."""
    tmp = tmp_path_factory.mktemp("live")
    out = tmp / "live.mcap"
    env = {**os.environ, "PYTHONUNBUFFERED": "1", "HANDTOOL_PROGRESS": "0"}
    cli = [sys.executable, "-m", "handtool.cli"]
    rig = subprocess.Popen(
        [*cli, "emulate", "rig", "--seconds", "30"],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=env,
    )
    try:
        board, tracker = _first_lines(rig, 2)
        cmd = [
            *cli,
            "record",
            "--board",
            board,
            "--tracker",
            tracker,
            "--calibration",
            str(_jaw_file(tmp)),
            "--duration",
            "4",
            "--live",
            "0",
            "-o",
            str(out),
        ]
        proc = subprocess.Popen(
            cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env
        )
        lines: list[str] = []
        try:
            url = None
            for line in proc.stderr:
                lines.append(line)
                m = re.search(r"live view: (ws://[\d.]+:\d+)", line)
                if m:
                    url = m.group(1)
                    break
            assert url is not None, "".join(lines)
            rest = threading.Thread(
                target=lambda: lines.extend(proc.stderr), daemon=True
            )
            rest.start()
            client = FoxgloveClient(url)
            client.run(lambda c: False, timeout=120)  # until the server leaves
            client.close()
            assert proc.wait(120) == 0, "".join(lines)
            rest.join(10)
        finally:
            proc.kill()
    finally:
        rig.send_signal(signal.SIGTERM)
        rig.wait(20)
    return client, out, url


def test_client_reads_advertised_channels_and_schemas(live_session):
    client, _, url = live_session
    assert url.startswith("ws://127.0.0.1:")  # loopback by default
    assert client.ws.subprotocol in SUBPROTOCOLS
    assert client.server_info["name"] == "handtool"
    by_topic = {c["topic"]: c for c in client.channels.values()}
    assert set(WANTED) <= set(by_topic), sorted(by_topic)
    assert by_topic["/glove/tf"]["schemaName"] == "foxglove.FrameTransforms"
    assert by_topic["/glove/bones"]["schemaName"] == "foxglove.SceneUpdate"
    assert by_topic["/polaris/tool/pose"]["schemaName"] == "foxglove.PoseInFrame"
    assert by_topic["/jaw"]["schemaName"] == "handtool.jaw"
    got = {t for t, _, _ in client.messages}
    assert {"/glove/tf", "/polaris/tool/pose", "/jaw", "/imu", "/stats"} <= got


def test_live_device_messages_are_the_recorded_ones(live_session):
    client, path, _ = live_session
    with open(path, "rb") as f:
        recorded = {
            (c.topic, m.log_time, bytes(m.data))
            for _, c, m in make_reader(f).iter_messages()
        }
    views = set(WANTED) - set(DEVICE_TOPICS)
    live = [m for m in client.messages if m[0] not in views]
    assert {t for t, _, _ in live} == set(DEVICE_TOPICS)
    assert len(live) > 500
    missing = [m[:2] for m in live if m not in recorded]
    assert not missing, missing[:5]
    # the views are the streams seen another way: live only, not in the file
    assert not {t for t, _, _ in recorded} & views


def test_live_hand_tool_and_jaw_match_the_recorded_frames(live_session):
    client, path, _ = live_session
    rec = read_session(path)
    imu, hx, pol = (rec.streams[k] for k in ("imu", "hx711", "polaris"))
    jaw = rec.calibration("jaw")
    from handtool.calibration import JawCalibration

    jaw = JawCalibration.from_dict(jaw)
    by_topic: dict[str, list[tuple[int, bytes]]] = {}
    for topic, t, data in client.messages:
        by_topic.setdefault(topic, []).append((t, data))

    # the hand: one transform per glove segment, stamped with an IMU frame's time
    decode = client.decoder("/glove/tf")
    names = rec.hand_model.sensor_names
    root_k = names.index(rec.hand_model.root)
    # no static pose given: each segment is its sensor (identity mounts)
    assert "calibration/static_pose.json" not in rec.attachments
    mounts = np.tile([1.0, 0.0, 0.0, 0.0], (len(names), 1))
    checked = 0
    for t, data in by_topic["/glove/tf"]:
        msg = decode(data)
        same_time = np.flatnonzero(imu.host_ns == t)  # frames of one read
        assert same_time.size
        by_child = {tr.child_frame_id: tr for tr in msg.transforms}
        root = by_child[f"glove/{rec.hand_model.root}"]
        assert root.parent_frame_id == "glove"
        got = [root.rotation.w, root.rotation.x, root.rotation.y, root.rotation.z]
        i = min(
            same_time,
            key=lambda i: np.abs(
                qmul(imu["quaternion"][i][root_k], mounts[root_k]) - got
            ).max(),
        )
        want = qmul(imu["quaternion"][i][root_k], mounts[root_k])
        # the view is of the frame as read, the file holds it as float32
        np.testing.assert_allclose(got, want, atol=1e-6)
        frames = {tr.child_frame_id for tr in msg.transforms}
        valid = dict(zip(names, imu["valid"][i], strict=True))
        for sensor in rec.hand_model.sensors:  # a segment shows while it and
            if sensor.parent is not None:  # its parent have an orientation
                shown = bool(valid[sensor.name] and valid[sensor.parent])
                assert (f"glove/{sensor.name}" in frames) == shown, sensor.name
        stamp = root.timestamp
        assert stamp.seconds * 10**9 + stamp.nanos == t
        checked += 1
    assert checked > 30

    # the tool: its pose in metres, at the Polaris frame's time
    decode = client.decoder("/polaris/tool/pose")
    for t, data in by_topic["/polaris/tool/pose"]:
        msg = decode(data)
        p = msg.pose.position
        same_time = np.flatnonzero(pol.host_ns == t)
        assert same_time.size
        err = [
            np.abs(pol["tool/translation"][i] / 1000.0 - [p.x, p.y, p.z]).max()
            for i in same_time
        ]
        assert min(err) < 1e-12
    assert len(by_topic["/polaris/tool/pose"]) > 60

    # the jaw: the angle of the recorded counts
    decode = client.decoder("/jaw")
    for t, data in by_topic["/jaw"]:
        msg = decode(data)
        i = int(np.flatnonzero(hx.counter == msg.counter)[0])
        assert hx.host_ns[i] == t and msg.counts == hx["counts"][i]
        assert msg.angle_deg == pytest.approx(float(jaw.apply([hx["counts"][i]])[0]))
    assert len(by_topic["/jaw"]) > 60

    # each IMU's validity and each device's statistics
    status = json.loads(by_topic["/glove/imus"][-1][1])
    assert [s["name"] for s in status["sensors"]] == list(names)
    stats = json.loads(by_topic["/stats"][-1][1])
    assert set(stats["devices"]) == {"imu-board", "polaris"}
    assert stats["streams"]["imu"]["rate_hz"] > 50
    assert {"dropped", "corrupt"} <= set(stats["devices"]["polaris"])


def test_view_plays_a_recording_back_through_the_same_server(live_session):
    from handtool.recording import play_recording

    _, path, _ = live_session
    with LiveView(port=0) as live:
        client = FoxgloveClient(f"ws://127.0.0.1:{live.port}")
        done = threading.Event()
        player = threading.Thread(
            target=lambda: (play_recording(path, live, speed=2.0), done.set()),
            daemon=True,
        )
        player.start()
        client.run(lambda c: done.is_set(), timeout=60)
        player.join(60)
        client.close()
    topics = {t for t, _, _ in client.messages}
    assert {"/glove/tf", "/jaw", "/polaris/tool/pose"} <= topics


def test_other_addresses_only_when_asked_with_a_warning():
    assert is_loopback("127.0.0.1") and is_loopback("::1")
    assert not is_loopback("0.0.0.0") and not is_loopback("192.168.1.2")
    with (
        pytest.warns(UserWarning, match="not loopback"),
        LiveView(host="0.0.0.0", port=0) as live,
    ):
        assert live.port > 0
    with pytest.raises(ValueError, match="--live port"):
        LiveView(port=70000)


def test_teleop_live_shows_command_safety_and_measured():
    """The TeleopLive of ``teleop --live`` on the emulated rig, with a real client."""
    from handtool.cli._rig import EmulatedRig
    from handtool.cli._teleop_live import TeleopLive
    from handtool.datasets import simulate_session
    from handtool.hand import default_hand_model
    from handtool.teleop import CommandSink, Teleoperator, quaternion_features

    class Fixed:  # a "model" that asks for more than the instrument allows
        def step(self, row):
            return np.array([10.0, 120.0, -5.0, 50.0])

    class Collect(CommandSink):
        def __init__(self):
            self.got = []

        def send(self, command):
            self.got.append(command)

    session = simulate_session(duration_s=20.0, random_state=3)
    sent = Collect()
    with EmulatedRig(session, tracker=True, loop=True) as rig, LiveView(port=0) as live:
        client = FoxgloveClient(
            f"ws://127.0.0.1:{live.port}",
            (*WANTED, "/teleop/command", "/teleop/measured"),
        )
        view = TeleopLive(live, hand_model=default_hand_model(), tracker=rig.polaris)
        op = Teleoperator(
            rig.board,
            Fixed(),
            view.sink(sent),
            features=view.features(quaternion_features),
        )
        runner = threading.Thread(target=lambda: op.run(duration_s=60), daemon=True)
        runner.start()

        def enough(c):
            topics = [t for t, _, _ in c.messages]
            measured = [  # a pose with both markers in view
                d
                for t, _, d in c.messages
                if t == "/teleop/measured" and b'"roll":null' not in d
            ]
            return (
                topics.count("/teleop/command") > 50
                and len(measured) > 10
                and {"/glove/tf", "/polaris/tool/pose"} <= set(topics)
            )

        client.run(enough, timeout=60)
        op.stop()
        runner.join(60)
        view.close()
        client.close()
    by_seq = {c.seq: c for c in sent.got}
    commands = [json.loads(d) for t, _, d in client.messages if t == "/teleop/command"]
    assert len(commands) > 50
    for msg in commands:
        cmd = by_seq[msg["seq"]]
        assert (msg["roll"], msg["pitch"], msg["yaw"], msg["jaw"]) == (
            cmd.roll,
            cmd.pitch,
            cmd.yaw,
            cmd.jaw,
        )
        assert msg["engaged"] and msg["held"] == cmd.held
        assert msg["clamped"] == ("clamped" in cmd.flags)
    assert any(m["clamped"] for m in commands)  # pitch 120 and jaw 50 are clamped
    assert max(m["pitch"] for m in commands) <= 90.0
    measured = [json.loads(d) for t, _, d in client.messages if t == "/teleop/measured"]
    seen = [m for m in measured if m["roll"] is not None]
    assert len(seen) > 10
    assert all(-180 <= m[k] <= 180 for m in seen for k in ("roll", "pitch", "yaw"))


def test_the_layout_in_docs_is_the_generated_one_and_reads_published_topics():
    from handtool.recording._layout import LAYOUT_TOPICS, foxglove_layout

    path = Path(__file__).parents[1] / "docs" / "foxglove" / "handtool-layout.json"
    assert path.read_text() == foxglove_layout(), (
        "regenerate docs/foxglove/handtool-layout.json from foxglove_layout()"
    )
    text = path.read_text()
    for topic in LAYOUT_TOPICS:
        assert f'"{topic}' in text, topic
    published = {*WANTED, "/teleop/command", "/teleop/measured"}
    assert set(LAYOUT_TOPICS) <= published
