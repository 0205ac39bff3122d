"""The IMUBoard driver over real byte streams: loop://, and the emulator on pty, TCP, pyserial."""

from __future__ import annotations

import re
import threading
import time
import tomllib
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import handtool.devices
from device_helpers import close_while_iterating, wait_for_lines
from handtool.devices import parse_device_url
from handtool.devices.imu_board import (
    BoardEmulator,
    BoardFrame,
    IMUBoard,
    demo_streams,
)
from handtool.devices.imu_board.codec import encode_legacy_frame, encode_v1_frame
from handtool.exceptions import DeviceError

N = 12
ROOT = Path(__file__).resolve().parents[1]


def v1(seq):
    return encode_v1_frame(
        seq=seq,
        time_us=seq * 10_000,
        q=[16384, 0, 0, 0] * N,
        cal=[255] * N,
        hx=(seq, 7, 0),
    )


def read_n(board, n, timeout=3.0):
    frames = []
    deadline = time.monotonic() + timeout
    while len(frames) < n and time.monotonic() < deadline:
        f = board.read(timeout=0.5)
        if f is not None:
            frames.append(f)
    return frames


def drain(board, sink, limit=5000):
    """Read until the driver raises (the test expects it to)."""
    for _ in range(limit):
        frame = board.read(timeout=1.0)
        if frame is not None:
            sink.append(frame)


@pytest.fixture(scope="module")
def streams():
    # 2 s at 1000 Hz: long enough that a late client still reads 150 frames.
    imu, hx = demo_streams(2000, rate_hz=1000.0, hx711_rate_hz=800.0, seed=3)
    valid = imu["valid"].copy()
    valid[50:60, 4] = False  # sensor 4 drops out for a while
    return imu.with_fields({"valid": valid}), hx


# ------------------------------------------------------------ loop://
def test_loop_url_reads_both_dialects_and_records():
    with IMUBoard("imu-board+pyserial://loop://", request_info=False) as board:
        assert board.read_nowait() is None
        board._port.write(v1(5) + encode_legacy_frame(-3, [(0, 0, 7071, 7071)] * N))
        a, b = board.read(timeout=2), board.read(timeout=2)
        assert isinstance(a, BoardFrame) and (a.dialect, b.dialect) == ("v1", "legacy")
        assert (a.counter, b.counter) == (5, 6)  # legacy continues the count
        records = a.stream_records()
        assert records["hx711"] == (5, {"counts": 7, "device_time_us": 0})
        assert records["imu"][1]["quaternion"].shape == (N, 4)
        assert board.stats.received == 2 and board.stats.corrupt == 0
        assert board.read(timeout=0.05) is None
    assert not board.is_open


@settings(max_examples=15, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.binary(max_size=600))
def test_random_bytes_through_the_driver(junk):
    """Whatever arrives, read() returns frames or None, and the next frame survives."""
    with IMUBoard("imu-board+pyserial://loop://", request_info=False) as board:
        board._port.write(junk + b"\n" + v1(1))
        frames = []
        while (f := board.read_nowait()) is not None:
            frames.append(f)
        assert frames and frames[-1].counter == 1
        assert board.stats.corrupt == len(board.corrupt_log)


def test_nonexistent_port_raises_device_error_with_checklist():
    board = IMUBoard("imu-board:///dev/ttyDOES-NOT-EXIST")
    assert not board.is_open  # the constructor does not connect
    with pytest.raises(DeviceError, match="dialout") as info:
        board.open()
    assert "/dev/ttyDOES-NOT-EXIST" in str(info.value)
    with pytest.raises(DeviceError, match="not open"):
        board.read()


def test_options_from_url_and_their_validation():
    board = IMUBoard("imu-board:///dev/ttyACM0?baud=115200&dialect=legacy")
    assert (board.baud, board.dialect) == (115200, "legacy")
    assert (
        IMUBoard(parse_device_url("imu-board:///dev/x?baud=9600"), baud=19200).baud
        == 19200
    )
    with pytest.raises(ValueError, match=r"unknown imu-board option\(s\) \['bauds'\]"):
        IMUBoard("imu-board:///dev/x?bauds=1")
    with pytest.raises(ValueError, match="dialect='v2'"):
        IMUBoard("imu-board:///dev/x", dialect="v2")
    with pytest.raises(ValueError, match="baud=-1"):
        IMUBoard("imu-board:///dev/x", baud=-1)


def test_registered_entry_point_names_this_class():
    eps = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"][
        "entry-points"
    ]
    module, _, name = eps["handtool.devices"]["imu-board"].partition(":")
    assert getattr(__import__(module, fromlist=[name]), name) is IMUBoard
    assert IMUBoard.plugin == "imu-board"
    assert handtool.devices.resolve("imu-board") is IMUBoard


def test_open_by_url_and_iterate():
    emu = BoardEmulator(rate_hz=1000.0)
    with emu.serve_pyserial() as address:
        board = handtool.devices.open(f"imu-board+pyserial://{address}")
        with board:
            counters = []
            for frame in board:
                counters.append(frame.counter)
                if len(counters) == 5:
                    break
        assert not board.is_open
    assert counters == list(range(counters[0], counters[0] + 5))


def test_frames_left_at_close_count_as_dropped_and_never_come_back():
    emu = BoardEmulator(rate_hz=1000.0)
    with emu.serve_pyserial() as address:
        board = IMUBoard(f"imu-board+pyserial://{address}").open()
        assert board.read(timeout=1.0) is not None
        while board.read_nowait() is not None:
            pass  # caught up
        wait_for_lines(emu, 20)  # they wait in the port; the next read parses all
        assert board.read(timeout=1.0) is not None
        board.close()
        # Every frame parsed was either read or counted when close() cut it.
        assert board.stats.dropped == board.parser.frames - board.stats.received
        assert board.stats.dropped >= 10
        reopened_ns = time.monotonic_ns()
        board.open()
        frame = board.read(timeout=1.0)
        board.close()
    assert frame.host_ns >= reopened_ns  # a fresh frame, not a stale one


@pytest.mark.parametrize("transport", ["pty", "tcp", "pyserial"])
def test_closing_from_another_thread_ends_iteration(transport):
    emu = BoardEmulator(rate_hz=500.0)
    with emu.serve(transport):
        board = IMUBoard(emu.server.device_url("imu-board")).open()
        frames, errors, alive = close_while_iterating(board, 5)
    assert not alive
    assert errors == [] and len(frames) >= 5
    assert board.connection_lost is None and not board.is_open


# ------------------------------------------------------------ emulator
@pytest.mark.parametrize("dialect", ["v1", "legacy"])
@pytest.mark.parametrize("transport", ["pty", "tcp", "pyserial"])
def test_emulator_frames_match_the_streams(streams, transport, dialect):
    imu, hx = streams
    emu = BoardEmulator(imu=imu, hx711=hx, dialect=dialect, loop=False)
    with emu.serve(transport), IMUBoard(emu.server.device_url("imu-board")) as board:
        frames = read_n(board, 150)
        info = board.info()
        stats = board.stats.as_dict()  # before close() reports the line it cuts
    assert len(frames) == 150
    assert stats["corrupt"] == 0 and stats["dropped"] == 0
    q = np.stack([f.quaternions for f in frames])
    valid = np.stack([f.valid for f in frames])
    if dialect == "v1":
        j = np.array([f.counter for f in frames]) - imu.counter[0]
        assert info.firmware == "handtool-emulator 1.0"
        assert info.config["protocol_version"] == 1
        np.testing.assert_array_equal(
            [f.device_time_us for f in frames], imu["device_time_us"][j]
        )
        tol = 2e-4  # Q14
    else:
        # Legacy frames carry no sequence: align on the first frame's values.
        # Legacy frames carry no sequence: find the first frame in the stream
        # by all 12 sensors at once (one sensor's motion repeats itself).
        match = np.nansum(
            np.abs(np.einsum("jsc,sc->js", imu["quaternion"], q[0])), axis=1
        )
        j0 = int(np.argmax(match))
        j = j0 + np.arange(len(frames))
        assert info.firmware.startswith("legacy firmware")
        tol = 3e-4  # 1e-4 scale
    np.testing.assert_array_equal(valid, imu["valid"][j])
    src = imu["quaternion"][j]
    err = np.abs(np.abs(np.sum(q * src, axis=-1)) - 1)[valid]
    assert err.max() < tol
    assert np.isnan(q[~valid]).all()
    # HX711: each new sample once, with the stream's counts (and counter, in v1).
    new = [f for f in frames if f.hx711_new]
    if dialect == "legacy":  # before the first HX711 sample the legacy board says 0
        new = [f for f in new if f.hx711_counts != 0]
    assert len(new) > 50
    for f in new:
        k = np.flatnonzero(hx["counts"] == f.hx711_counts)
        assert k.size
        if dialect == "v1":
            assert hx.counter[k[0]] == f.hx711_counter
            assert hx["device_time_us"][k[0]] == f.hx711_time_us


@pytest.mark.parametrize(
    ("rate_hz", "tick_s"), [(50.0, 0.0025), (100.0, 0.0025), (1000.0, 0.001)]
)
def test_emulator_sends_each_line_within_a_short_tick_of_its_time(rate_hz, tick_s):
    """A line leaves at the first tick after it is due. With 10 ms ticks a
    100 Hz board held every line back by a steady phase of up to 10 ms, and
    a late tick sent the next line early against it: receipt times in two
    bands, which read as clock drift in a 14 s recording."""
    emu = BoardEmulator(rate_hz=rate_hz)
    assert emu.tick_interval == pytest.approx(tick_s)


def test_emulator_faults_are_counted_never_hidden(streams):
    imu, hx = streams
    emu = BoardEmulator(imu=imu, hx711=hx, rate_hz=2000.0, seed=1)
    emu.garbage_rate = 0.05
    emu.faults.truncate_rate = 0.05
    emu.faults.corrupt_rate = 0.05
    # Lines in two pieces 2 ms apart: at 2000 Hz the lines behind wait for
    # the second piece, as on a real line, so a split costs no line.
    emu.faults.split_rate = 0.1
    emu.set_missing([2])
    with emu.serve_pyserial(), IMUBoard(emu.server.device_url("imu-board")) as board:
        frames = read_n(board, 400)
        assert len(frames) == 400
        emu.disconnect(hold=True)  # stop the stream, then take every frame parsed
        with pytest.raises(DeviceError):
            drain(board, frames)
    counters = np.array([f.counter for f in frames])
    assert np.all(np.diff(counters) >= 1)
    # Every frame the emulator sent is either delivered or counted as dropped.
    assert board.stats.dropped == counters[-1] - counters[0] + 1 - len(frames)
    # Frames were lost only to the injected faults, and each left a record.
    faulty = sum(emu.faults.counts[k] for k in ("truncate", "corrupt"))  # not split
    assert 0 < board.stats.dropped <= faulty
    assert emu.faults.counts["truncate"] > 0 and emu.counters["errors"] == 0
    assert board.stats.corrupt >= board.stats.dropped + 1  # + the garbage bursts
    assert any("garbage before a line" in r.reason for r in board.corrupt_log)
    valid = np.stack([f.valid for f in frames])
    assert not valid[:, 2].any() and valid[:, [0, 1, 3]].all()


def test_legacy_300_byte_buffer_cuts_every_full_line():
    emu = BoardEmulator(dialect="legacy", rate_hz=500.0, legacy_buffer=300)
    with emu.serve_pyserial(), IMUBoard(emu.server.device_url("imu-board")) as board:
        assert board.read(timeout=0.3) is None
        assert board.stats.corrupt > 10
        assert all("300-byte buffer" in r.reason for r in list(board.corrupt_log)[1:])
    # Salvaging keeps the sensors that arrived before the cut, still counted.
    with emu.serve_pyserial() as address:
        url = f"imu-board+pyserial://{address}"
        with IMUBoard(url, salvage_truncated=True) as board:
            frames = read_n(board, 20)
    valid = np.stack([f.valid for f in frames])
    assert len(frames) == 20 and valid[:, :5].all() and not valid[:, -1].any()
    assert board.stats.corrupt >= 20
    assert all("salvaged" in r.reason for r in list(board.corrupt_log)[1:])


@pytest.mark.parametrize("transport", ["pyserial", "pty"])
def test_unplug_keeps_frames_reports_and_reconnects(tmp_path, transport):
    emu = BoardEmulator(rate_hz=500.0)
    options = {"link": str(tmp_path / "board")} if transport == "pty" else {}
    with emu.serve(transport, **options):
        board = IMUBoard(emu.server.device_url("imu-board")).open()
        before = read_n(board, 20)
        emu.disconnect(hold=True)
        with pytest.raises(DeviceError, match="reconnect"):
            drain(board, before)  # frames already received still come first
        assert board.stats.received == len(before) >= 20
        assert board.connection_lost is not None
        with pytest.raises(DeviceError):
            board.reconnect()  # still unplugged
        emu.reconnect()
        time.sleep(0.05)
        board.reconnect()
        after = read_n(board, 10)
        board.close()
    assert len(after) == 10 and board.stats.reconnects == 1
    assert after[0].counter > before[-1].counter
    assert board.stats.dropped >= after[0].counter - before[-1].counter - 1 > 0


def test_tcp_disconnect_and_board_restart():
    emu = BoardEmulator(rate_hz=500.0)
    with emu.serve_tcp(), IMUBoard(emu.server.device_url("imu-board")) as board:
        assert len(read_n(board, 5)) == 5
        emu.restart()
        later = read_n(board, 5)
        assert board.restarts == 1 and len(later) == 5
        emu.disconnect()
        with pytest.raises(DeviceError, match="stopped answering|disconnected"):
            drain(board, [])
        board.reconnect()
        assert len(read_n(board, 5)) == 5


@pytest.mark.parametrize("dialect", ["v1", "legacy"])
def test_emulator_plays_a_simulated_session(dialect):
    from handtool.datasets import simulate_session

    session = simulate_session(duration_s=5.0, random_state=0, imu_dropout_per_min=30)
    imu, hx = session.streams["imu"], session.streams["hx711"]
    emu = BoardEmulator(imu=imu, hx711=hx, dialect=dialect, rate_hz=1000.0, loop=False)
    with emu.serve_pyserial(), IMUBoard(emu.server.device_url("imu-board")) as board:
        frames = read_n(board, 300)
        corrupt = board.stats.corrupt  # before close() reports the line it cuts
    assert len(frames) == 300 and corrupt == 0
    valid = np.stack([f.valid for f in frames])
    q = np.stack([f.quaternions for f in frames])
    if dialect == "v1":
        j = np.searchsorted(imu.counter, [f.counter for f in frames])
        np.testing.assert_array_equal(imu.counter[j], [f.counter for f in frames])
        np.testing.assert_array_equal(valid, imu["valid"][j])
        dot = np.abs(np.sum(q * imu["quaternion"][j], axis=-1))[valid]
        assert np.abs(dot - 1).max() < 2e-4
        new = [f for f in frames if f.hx711_new]
        np.testing.assert_array_equal(
            [f.hx711_counts for f in new],
            hx["counts"][np.searchsorted(hx.counter, [f.hx711_counter for f in new])],
        )
    assert (~valid).any()  # the session's dropouts arrive flagged
    assert np.isnan(q[~valid]).all() and np.isfinite(q[valid]).all()


def test_a_healthy_legacy_boot_shows_its_banner_as_text_and_no_corrupt_line():
    emu = BoardEmulator(dialect="legacy", rate_hz=200.0)
    with (
        emu.serve_pyserial() as address,
        IMUBoard(f"imu-board+pyserial://{address}") as board,
    ):
        frames = read_n(board, 30)
        stats = board.stats.as_dict()
        text = board.text_lines
    assert len(frames) == 30 and stats["corrupt"] == 0
    assert stats["text"] == len(text) == len(emu.banner) >= 50
    assert text[0] == b"Glove IMU board starting"


def test_a_legacy_board_skipping_sensor_5_still_delivers_frames():
    emu = BoardEmulator(dialect="legacy", rate_hz=200.0)
    emu.frame_line = lambda i, f=emu.frame_line: _drop_key(f(i), b"S5")
    with (
        emu.serve_pyserial() as address,
        IMUBoard(f"imu-board+pyserial://{address}") as board,
    ):
        frames = read_n(board, 20)
        assert board.bad_entries[5] >= 20 and board.stats.partial >= 20
    assert len(frames) == 20 and board.stats.corrupt == 0
    assert all(f.valid.sum() == 11 and not f.valid[5] for f in frames)


def _drop_key(line, key):
    return re.sub(rb',"' + key + rb'":\[[^\]]*\]', b"", line)


def test_iteration_rides_out_a_cable_pull_and_replug(tmp_path):
    emu = BoardEmulator(rate_hz=500.0)
    with emu.serve_pty(link=tmp_path / "board"):
        board = IMUBoard(emu.server.device_url("imu-board")).open()
        frames, errors = [], []

        def consume():
            try:
                for frame in board:
                    frames.append(frame)
            except Exception as err:
                errors.append(err)

        reader = threading.Thread(target=consume, daemon=True)
        reader.start()
        deadline = time.monotonic() + 10
        while len(frames) < 20 and time.monotonic() < deadline:
            time.sleep(0.005)
        n_before = len(frames)
        emu.disconnect(hold=True)  # the cable is out: the port vanishes
        while board.connection_lost is None and time.monotonic() < deadline:
            time.sleep(0.005)
        pulled = board.connection_lost is not None
        emu.reconnect()  # plugged back in
        while board.stats.outages < 1 and time.monotonic() < deadline:
            time.sleep(0.005)
        target = len(frames) + 20
        while len(frames) < target and time.monotonic() < deadline:
            time.sleep(0.005)
        board.close()
        reader.join(5)
    assert pulled and not errors and not reader.is_alive()
    assert n_before >= 20 and len(frames) >= n_before + 20
    assert board.stats.outages == 1 and board.stats.reconnects == 1
    assert board.stats.outage_s > 0
    counters = [f.counter for f in frames]
    assert counters == sorted(counters)  # the gap stays a gap, nothing invented
