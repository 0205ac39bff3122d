"""Teleoperation: safety rules, sinks, and the loop's behaviour on bad input."""

from __future__ import annotations

import io
import json
import socket
import time
from types import SimpleNamespace

import numpy as np
import pytest
from mcap.reader import make_reader

from handtool.teleop import (
    CommandSink,
    MCAPSink,
    SafetyLimits,
    StreamSink,
    Teleoperator,
    ToolCommand,
    UDPSink,
)


class Collect(CommandSink):
    def __init__(self):
        self.commands: list[ToolCommand] = []

    def send(self, command):
        self.commands.append(command)


class Constant:
    """A stepper that predicts a fixed command (the model is not under test here)."""

    def __init__(self, value):
        self.value = np.asarray(value, dtype=float)

    def step(self, row):
        assert row.shape == (48,)
        return self.value


#: Limits whose staleness a busy machine's scheduling cannot reach, for the
#: tests about something else.
RELAXED = SafetyLimits(stale_after_s=5.0)
#: Frames stamped this far ahead stay fresh while a test runs (where the
#: stale limit itself is part of the test).
AHEAD_NS = 10**9


def frame(counter, *, valid=True, age_s=0.0, t_ns=None):
    v = np.ones(12, bool)
    if not valid:
        v[3] = False
    host = (t_ns if t_ns is not None else time.monotonic_ns()) - int(age_s * 1e9)
    return SimpleNamespace(
        host_ns=host,
        counter=counter,
        quaternions=np.tile([1.0, 0, 0, 0], (12, 1)),
        valid=v,
    )


def test_limits_clamp_and_rate_limit_the_short_way_round():
    limits = SafetyLimits(max_rate=(100.0, 100.0, 100.0, 50.0))
    out, flags = limits.apply(
        np.array([-175.0, 0.0, 0.0, 10.0]), np.array([175.0, 0.0, 0.0, 10.0]), 0.02
    )
    # -175 is 10 deg from 175 across the wrap; 2 deg allowed in 20 ms
    np.testing.assert_allclose(out, [177.0, 0.0, 0.0, 10.0])
    assert flags == ("rate_limited",)
    out, flags = limits.apply(np.array([0.0, 95.0, 0.0, -3.0]), None, 0.02)
    np.testing.assert_allclose(out, [0.0, 90.0, 0.0, 0.0])
    assert flags == ("clamped",)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"low": (0, 0, 0)}, "4 finite numbers"),
        ({"low": (0, 0, 0, 40.0)}, "must not exceed"),
        ({"max_rate": (1, 1, 1, 0)}, "max_rate=.* must be 4 finite numbers > 0"),
        ({"stale_after_s": 0}, "stale_after_s"),
    ],
)
def test_limits_reject_nonsense(kwargs, message):
    with pytest.raises(ValueError, match=message):
        SafetyLimits(**kwargs)


def test_sensor_loss_and_stale_frames_hold_the_last_command():
    sink = Collect()
    op = Teleoperator(None, Constant([1.0, 2.0, 3.0, 4.0]), sink, limits=RELAXED)
    assert op.process(frame(0, valid=False)) is None  # nothing to hold yet
    good = op.process(frame(1))
    held = op.process(frame(2, valid=False))
    stale = op.process(frame(3, age_s=30.0))
    quiet = op.tick()
    assert not good.held
    for cmd, reason in ((held, "sensor_loss"), (stale, "stale"), (quiet, "stale")):
        assert cmd.held
        assert cmd.flags == (reason,)
        assert (cmd.roll, cmd.pitch, cmd.yaw, cmd.jaw) == (1.0, 2.0, 3.0, 4.0)
    assert good.flags == ("first",)  # the instrument's pose was not given
    assert op.stats.flags == {"first": 1, "sensor_loss": 2, "stale": 2}
    assert op.stats.held == 3
    assert op.stats.commands == 4


def test_non_finite_prediction_is_never_sent():
    sink = Collect()
    op = Teleoperator(None, Constant([0.0, 0.0, 0.0, 5.0]), sink, limits=RELAXED)
    op.process(frame(0))
    op.stepper = Constant([np.nan, 0.0, 0.0, 5.0])
    cmd = op.process(frame(1))
    assert cmd.held
    assert cmd.flags == ("non_finite",)
    assert np.isfinite([cmd.roll, cmd.jaw]).all()


def test_engage_signal_gates_motion():
    engaged = {"on": False}
    sink = Collect()
    limits = SafetyLimits(max_rate=(100.0, 100.0, 100.0, 100.0), stale_after_s=5.0)
    op = Teleoperator(
        None,
        Constant([50.0, 0.0, 0.0, 20.0]),
        sink,
        limits=limits,
        engage=lambda: engaged["on"],
    )
    t0 = time.monotonic_ns()
    assert op.process(frame(0, t_ns=t0)) is None  # disengaged, nothing to hold
    engaged["on"] = True
    first = op.process(frame(1, t_ns=t0))
    assert (first.roll, first.jaw, first.flags) == (50.0, 20.0, ("first",))
    engaged["on"] = False
    off = op.process(frame(2, t_ns=t0 + 20_000_000))
    tick = op.tick()
    for cmd in (off, tick):
        assert cmd.held
        assert not cmd.engaged
        assert (cmd.roll, cmd.jaw) == (50.0, 20.0)
    assert off.flags == ("disengaged",)
    assert op.stats.disengaged == 2


def test_rate_limit_ramps_from_the_start_pose_and_after_a_hold():
    limits = SafetyLimits(max_rate=(100.0, 100.0, 100.0, 100.0), stale_after_s=0.1)
    stepper = Constant([50.0, 0.0, 0.0, 20.0])
    op = Teleoperator(
        None, stepper, Collect(), limits=limits, start=(0.0, 0.0, 0.0, 0.0)
    )
    t0 = time.monotonic_ns() + AHEAD_NS
    first = op.process(frame(0, t_ns=t0))
    assert (first.roll, first.jaw) == (0.0, 0.0)  # no time has passed yet
    second = op.process(frame(1, t_ns=t0 + 20_000_000))
    assert (second.roll, second.jaw) == pytest.approx((2.0, 2.0))
    assert second.flags == ("rate_limited",)
    # two seconds of sensor loss, then the glove is back: no jump, at most
    # max_rate * stale_after_s
    op.process(frame(2, valid=False, t_ns=t0 + 40_000_000))
    stepper.value = np.array([-50.0, 0.0, 0.0, 0.0])
    back = op.process(frame(3, t_ns=t0 + 2_040_000_000))
    assert back.roll == pytest.approx(2.0 - 10.0)
    with pytest.raises(ValueError, match="start=.* must be 4 finite"):
        Teleoperator(None, stepper, Collect(), start=(0.0, np.nan, 0.0, 0.0))


def test_narrow_limits_are_never_crossed_the_short_way():
    limits = SafetyLimits(
        low=(-170, -90, -180, 0), high=(170, 90, 180, 30), max_rate=(1000.0,) * 4
    )
    op = Teleoperator(
        None,
        Constant([-160.0, 0.0, 0.0, 0.0]),
        Collect(),
        limits=limits,
        start=(160.0, 0, 0, 0),
    )
    t0 = time.monotonic_ns() + AHEAD_NS
    rolls = [op.process(frame(i, t_ns=t0 + i * 20_000_000)).roll for i in range(40)]
    assert rolls[-1] == -160.0  # it arrives...
    assert all(-170.0 <= r <= 170.0 for r in rolls)  # ...inside the limits


def test_repeated_runs_count_each_call_and_log_valid_json(tmp_path):
    class Silent:
        stats = SimpleNamespace(dropped=0)

        def read(self, timeout):
            return None

    log = tmp_path / "log.json"
    op = Teleoperator(
        Silent(),
        Constant([0.0] * 4),
        Collect(),
        limits=SafetyLimits(stale_after_s=0.01),
        log_path=log,
    )
    op.run(duration_s=0.05)
    summary = json.loads(log.read_text())
    assert summary["latency_p50_us"] is None  # not NaN, which strict JSON lacks
    assert summary["commands"] == 0


def test_udp_sink_delivers_json_datagrams_and_counts_refusals():
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    sink = UDPSink(port=rx.getsockname()[1])
    op = Teleoperator(None, Constant([1.0, -2.0, 3.0, 4.0]), sink, limits=RELAXED)
    op.process(frame(42))
    msg = json.loads(rx.recv(4096))
    assert msg["frame_counter"] == 42
    assert msg["pitch"] == -2.0
    assert msg["engaged"]
    assert not msg["held"]
    rx.close()
    for _ in range(3):  # loopback reports the closed port on a later send
        op.process(frame(43))
    assert sink.refused >= 1
    sink.close()


def command(**fields):
    """A ToolCommand with small made-up numbers, ``fields`` replaced."""
    base = {"seq": 1, "frame_counter": 2, "frame_host_ns": 3, "sent_ns": 4}
    return ToolCommand(**{**base, "roll": 1, "pitch": 2, "yaw": 3, "jaw": 4, **fields})


def test_stream_and_mcap_sinks(tmp_path):
    buf = io.StringIO()
    cmd = command(flags=("clamped",))
    StreamSink(buf).send(cmd)
    assert json.loads(buf.getvalue())["flags"] == ["clamped"]
    path = tmp_path / "teleop.mcap"
    with MCAPSink(path) as sink:
        sink.send(cmd)
    with open(path, "rb") as f:
        reader = make_reader(f)
        ((schema, channel, message),) = list(reader.iter_messages())
    assert channel.topic == "/teleop/command"
    assert schema.encoding == "jsonschema"
    assert json.loads(message.data)["yaw"] == 3


def test_mcap_sink_appears_whole_or_not_at_all(tmp_path):
    path = tmp_path / "teleop.mcap"
    cmd = command()

    def failing_session():
        with MCAPSink(path) as sink:
            sink.send(cmd)
            assert not path.exists()  # under a temporary name until closed
            raise RuntimeError("robot fault")

    with pytest.raises(RuntimeError, match="robot fault"):
        failing_session()
    assert list(tmp_path.iterdir()) == []
    with MCAPSink(path) as sink:
        sink.send(cmd)
    assert [p.name for p in tmp_path.iterdir()] == ["teleop.mcap"]


def test_unwritable_mcap_path_is_a_clear_error(tmp_path):
    from handtool.exceptions import RecordingError

    with pytest.raises(RecordingError, match="cannot write"):
        MCAPSink(tmp_path / "missing-dir" / "x.mcap")


def test_session_log_and_status_line(tmp_path):
    class Frames:
        """Yields a few frames, then nothing (the glove went quiet)."""

        stats = SimpleNamespace(dropped=0)

        def __init__(self):
            self.n = 0

        def read(self, timeout):
            self.n += 1
            if self.n <= 5:
                return frame(self.n)
            time.sleep(timeout)
            return None

    log = tmp_path / "session.json"
    op = Teleoperator(
        Frames(),
        Constant([0.0, 0.0, 0.0, 1.0]),
        Collect(),
        log_path=log,
        # generous: a frame this test makes must not turn stale while a busy
        # machine schedules something else
        limits=SafetyLimits(stale_after_s=1.0),
    )
    stats = op.run(max_frames=5)
    summary = json.loads(log.read_text())
    assert summary["frames"] == 5
    assert summary["commands"] == 5
    assert summary["latency_p99_us"] >= summary["latency_p50_us"] > 0
    assert "Hz" in stats.status_line()


def test_glove_drives_the_instrument_through_the_real_driver_and_emulator():
    """Board emulator -> IMUBoard driver -> stepper -> limits -> UDP, end to end."""
    from handtool.devices.imu_board import BoardEmulator, IMUBoard, demo_streams
    from handtool.estimators import make_study_pipeline
    from handtool.streaming import make_stepper

    imu, hx = demo_streams()
    X = imu["quaternion"].reshape(len(imu), -1)
    rng = np.random.default_rng(0)
    y = np.c_[
        X[:, :3] * 30 + rng.normal(size=(len(X), 3)), np.clip(X[:, 5] * 20 + 10, 0, 30)
    ]
    model = make_study_pipeline("linear", joint_angles=True).fit(X, y)

    class Recording:
        def __init__(self, stepper):
            self.stepper, self.rows = stepper, []

        def step(self, row):
            self.rows.append(row.copy())
            return self.stepper.step(row)

    stepper = Recording(make_stepper(model))
    rx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    rx.bind(("127.0.0.1", 0))
    rx.settimeout(2.0)
    emu = BoardEmulator(imu=imu, hx711=hx, rate_hz=200.0, seed=1)
    with (
        emu.serve_pyserial() as address,
        IMUBoard(f"imu-board+pyserial://{address}") as board,
        UDPSink(port=rx.getsockname()[1]) as sink,
    ):
        op = Teleoperator(
            board, stepper, sink, limits=SafetyLimits(max_rate=(1e6,) * 4)
        )
        stats = op.run(max_frames=40)
        emu.set_missing([4])
        held_before = stats.held
        stats = op.run(max_frames=60)
    datagrams = []
    rx.settimeout(0.3)
    try:
        while True:
            datagrams.append(json.loads(rx.recv(4096)))
    except TimeoutError:
        pass
    rx.close()
    moving = [d for d in datagrams if not d["held"]]
    assert len(moving) == len(stepper.rows) >= 30
    expected = model.predict(np.array(stepper.rows))
    got = np.array([[d["roll"], d["pitch"], d["yaw"], d["jaw"]] for d in moving])
    clipped = np.clip(expected, SafetyLimits().low, SafetyLimits().high)
    # Frames read in one burst share a receipt time, so the rate limit lets the
    # later ones move (almost) nothing; every other command is the prediction.
    free = np.array(["rate_limited" not in d["flags"] for d in moving])
    assert free.sum() >= 20
    np.testing.assert_allclose(got[free], clipped[free], atol=1e-5)
    # the missing sensor is sensor loss: the last command is held, never extrapolated
    assert stats.held > held_before
    assert stats.flags["sensor_loss"] >= 1
    held = [d for d in datagrams if d["held"]]
    assert all(d["flags"] == ["sensor_loss"] for d in held)
    assert stats.latency_us(99) > 0
