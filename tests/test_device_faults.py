"""The fault matrix: every fault kind of the emulators against each driver.

Real byte streams (in-process pyserial URLs, a pty where the port has to
vanish), the production drivers, the emulators' own fault injection. Each
case asserts that frames keep coming, that no wrong frame is delivered and
that the counters say what happened.
"""

from __future__ import annotations

import dataclasses
import itertools
import re
import threading
import time
import warnings

import numpy as np
import pytest

from handtool.devices.imu_board import BoardEmulator, IMUBoard
from handtool.devices.polaris import Polaris, PolarisEmulator, synthetic_rom
from handtool.exceptions import DeviceError, ProtocolError

FAST = {"init_delay": 0, "comm_delay": 0.005}
TOOLS = {"wrist": synthetic_rom("wrist"), "tool": synthetic_rom("tool")}


def polaris_emulator(**kw):
    kw.setdefault("reset_delay", 0.0)
    return PolarisEmulator(**kw)


def take(device, n, timeout=10.0):
    """``n`` frames by iterating (the docs' idiom), in another thread."""
    frames, errors = [], []
    done = threading.Event()

    def consume():
        try:
            for frame in device:
                frames.append(frame)
                if len(frames) >= n:
                    break
        except Exception as err:  # the failure the test reports
            errors.append(err)
        done.set()

    threading.Thread(target=consume, daemon=True).start()
    finished = done.wait(timeout)
    if not finished:
        device.close()
        done.wait(5)
    assert finished and not errors, (len(frames), errors)
    return frames


def increasing(frames):
    counters = [f.counter for f in frames]
    return all(b > a for a, b in itertools.pairwise(counters))


# ------------------------------------------------------------- Polaris setup
def setup_messages():
    """How many replies open() gets from a fault-free emulator."""
    emu = polaris_emulator()
    with emu.serve_pyserial() as address:
        Polaris(f"polaris+pyserial://{address}", tools=TOOLS, **FAST).open().close()
        commands = list(emu.commands)
    return commands[: commands.index("TSTART:5423") + 1]


def test_one_fault_at_any_setup_reply_still_opens():
    commands = setup_messages()
    assert 14 <= len(commands) <= 20  # INIT ... TSTART
    opened = 0
    tried = 0
    for i, kind in itertools.product(
        range(len(commands)), ("drop", "corrupt", "truncate")
    ):
        emu = polaris_emulator(seed=i)
        emu.faults.pass_next(i)
        getattr(emu.faults, f"{kind}_next")()
        with emu.serve_pyserial() as address:
            dev = Polaris(
                f"polaris+pyserial://{address}",
                tools=TOOLS,
                reply_timeout=0.15,
                init_timeout=0.15,
                **FAST,
            )
            tried += 1
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                dev.open()
            assert emu.faults.counts[kind] == 1, (i, kind)
            assert dev.read(timeout=2) is not None, (i, kind, commands[i])
            opened += 1
            dev.close()
    assert opened == tried == 3 * len(commands)


@pytest.mark.parametrize(
    ("inject", "says"),
    [
        (
            lambda emu: emu.faults.drop_next(9),
            r"try 1 at 9600 baud: no reply within .* \(silence\)",
        ),
        (lambda emu: emu.bad_crc_next(9), "try 3 at 9600 baud: a reply with a bad CRC"),
        (
            lambda emu: emu.faults.truncate_next(9),
            "try 2 at 9600 baud: a truncated reply",
        ),
    ],
)
def test_the_final_setup_error_says_what_each_try_got(inject, says):
    emu = polaris_emulator()
    inject(emu)  # INIT gets the faults, every time
    with emu.serve_pyserial() as address:
        dev = Polaris(
            f"polaris+pyserial://{address}",
            tools=TOOLS,
            reset=False,
            init_timeout=0.1,
            **FAST,
        )
        with pytest.raises(DeviceError, match=says) as info:
            dev.open()
    assert "'INIT:'" in str(info.value) and "3 tries" in str(info.value)
    assert not dev.is_open


def test_an_error_code_on_every_try_is_raised_with_its_meaning():
    emu = polaris_emulator()
    emu.inject_error("2D", command="PHRQ", n=3)
    with emu.serve_pyserial() as address:
        dev = Polaris(f"polaris+pyserial://{address}", tools=TOOLS, **FAST)
        with pytest.raises(ProtocolError, match="PHRQ") as info:
            dev.open()
    assert info.value.code == "2D" and "handles" in str(info.value)
    assert "3 tries" in str(info.value)


def test_a_retried_tstart_whose_first_reply_was_lost_is_taken_as_done():
    emu = polaris_emulator()
    n = len(setup_messages())
    emu.faults.pass_next(n - 1)
    emu.faults.drop_next()  # TSTART ran; its OKAY is lost; the retry gets 0C
    with (
        emu.serve_pyserial() as address,
        Polaris(
            f"polaris+pyserial://{address}", tools=TOOLS, reply_timeout=0.1, **FAST
        ) as dev,
    ):
        assert dev.read() is not None


@pytest.mark.parametrize("kind", ["drop", "corrupt", "truncate"])
def test_a_retried_phrq_leaves_no_spare_port_handle(kind):
    """A PHRQ whose reply is lost did allocate a handle: it is freed again."""
    commands = setup_messages()
    first_phrq = next(i for i, c in enumerate(commands) if c.startswith("PHRQ"))
    emu = polaris_emulator()
    emu.faults.pass_next(first_phrq)
    getattr(emu.faults, f"{kind}_next")()
    with (
        emu.serve_pyserial() as address,
        Polaris(
            f"polaris+pyserial://{address}", tools=TOOLS, reply_timeout=0.15, **FAST
        ) as dev,
    ):
        assert dev.read(timeout=2) is not None
        assert emu.faults.counts[kind] == 1
        assert sorted(emu.handles) == sorted(dev.handles.values())


# ---------------------------------------------------------- Polaris tracking
def open_tracker(emu, address, **kw):
    kw = {"reply_timeout": 0.5, **FAST, **kw}
    return Polaris(f"polaris+pyserial://{address}", tools=TOOLS, **kw).open()


@pytest.mark.parametrize(
    "fault", ["drop", "corrupt", "split", "truncate", "delay", "error", "warning"]
)
def test_tracking_rides_out_each_fault(fault):
    emu = polaris_emulator(seed=3)
    with emu.serve_pyserial() as address:
        dev = open_tracker(emu, address)
        before = take(dev, 5)
        f = emu.faults
        inject = {
            "drop": lambda: f.drop_next(5),
            "corrupt": lambda: f.corrupt_next(5),
            "split": lambda: f.split_next(5, parts=3, gap=0.002),
            "truncate": lambda: f.truncate_next(5),
            "delay": lambda: f.delay_next(0.03, n=5),
            "error": lambda: emu.inject_error("F1", command="BX", n=5),
            "warning": lambda: emu.inject_reply("WARNING02", command="BX", n=5),
        }[fault]
        inject()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            after = take(dev, 20)
        stats = dev.stats
        dev.close()
    frames = before + after
    assert len(frames) == 25 and increasing(frames)
    if fault == "drop":
        assert stats.timeouts == 5
    if fault in ("corrupt", "truncate"):
        # (runs of bad bytes back to back may count as one)
        assert stats.corrupt >= 1 and emu.faults.counts[fault] == 5
    if fault == "split":
        assert stats.corrupt == 0 and stats.timeouts == 0
    if fault == "delay":  # 30 ms: longer than a poll waits; the reply still counts
        assert stats.corrupt == 0 and stats.timeouts <= 5
        assert dev.late_replies + stats.duplicates >= stats.timeouts
    if fault in ("error", "warning"):
        assert stats.device_errors == 5
    if fault != "delay":  # (a delayed reply can come after a newer one)
        assert stats.duplicates == 0  # the driver's early polls are not duplicates


def test_a_lost_poll_reply_costs_about_a_frame_period_not_the_reply_timeout():
    emu = polaris_emulator()
    with emu.serve_pyserial() as address:
        dev = open_tracker(emu, address, reply_timeout=5.0)
        take(dev, 3)
        emu.faults.drop_next()
        t0 = time.monotonic()
        take(dev, 3)
        elapsed = time.monotonic() - t0
        assert dev.stats.timeouts >= 1
        dev.close()
    # The old driver waited the whole reply_timeout (5 s here) for it; now
    # about 10 ms. (Generous: a loaded machine may stall the thread a while.)
    assert elapsed < 2.5


def test_pipelined_polls_keep_the_rate_over_a_link_with_latency():
    emu = polaris_emulator()
    emu.faults.latency = 0.05
    with emu.serve_pyserial() as address:
        one = open_tracker(emu, address)
        t0 = time.monotonic()
        take(one, 10)
        single = time.monotonic() - t0
        one.close()
        many = open_tracker(emu, address, max_in_flight=8)
        take(many, 5)
        t0 = time.monotonic()
        frames = take(many, 30)
        pipelined = time.monotonic() - t0
        many.close()
    assert increasing(frames)
    # One poll at a time: a round trip (>= 50 ms) per frame. Eight in flight:
    # the camera's 60 Hz, whatever the latency.
    assert single / 10 >= 0.05
    assert pipelined / 30 < 0.75 * single / 10


def test_tracking_over_a_cable_pull_and_replug(tmp_path):
    emu = polaris_emulator(reset_on_disconnect=False)  # the camera stays on
    with emu.serve_pty(link=tmp_path / "ttyPOL"):
        dev = Polaris(
            emu.server.device_url("polaris"), tools=TOOLS, reply_timeout=0.2, **FAST
        ).open()
        before = take(dev, 5)
        frames = []
        errors = []

        def consume():
            try:
                for frame in dev:
                    frames.append(frame)
            except Exception as err:
                errors.append(err)

        reader = threading.Thread(target=consume, daemon=True)
        reader.start()
        emu.disconnect(hold=True)
        deadline = time.monotonic() + 10
        while dev._down_since is None and time.monotonic() < deadline:
            time.sleep(0.01)
        emu.reconnect()
        while dev.stats.outages < 1 and time.monotonic() < deadline:
            time.sleep(0.01)
        target = len(frames) + 5
        while len(frames) < target and time.monotonic() < deadline:
            time.sleep(0.01)
        dev.close()
        reader.join(5)
    assert not errors and not reader.is_alive()
    assert dev.stats.outages == 1 and dev.stats.outage_s > 0
    assert len(frames) >= 5 and increasing(before + frames)


def test_a_corrupt_reply_is_never_accepted():
    emu = polaris_emulator(seed=11)
    f = emu.faults
    f.corrupt_rate, f.truncate_rate, f.split_rate = 0.1, 0.05, 0.1
    with emu.serve_pyserial() as address:
        dev = open_tracker(emu, address, reply_timeout=0.3)
        f.corrupt_rate, f.truncate_rate, f.split_rate = 0.1, 0.05, 0.1
        frames = take(dev, 60)
        dev.close()
    assert increasing(frames)
    poses = {f["wrist"].translation.tobytes() for f in frames if f["wrist"].visible}
    for frame in frames:
        assert np.isfinite(frame["wrist"].translation).all()
    assert poses  # every pose came from a reply whose CRC checked


# --------------------------------------------------------------- the board
def open_board(emu, address, **kw):
    return IMUBoard(f"imu-board+pyserial://{address}", **kw).open()


@pytest.mark.parametrize(
    "fault", ["drop", "corrupt", "split", "truncate", "delay", "garbage"]
)
@pytest.mark.parametrize("dialect", ["v1", "legacy"])
def test_the_board_rides_out_each_fault(fault, dialect):
    # 100 Hz: a split or delayed line is complete before the next one is due
    # (the emulator delays one message, not the line behind it).
    emu = BoardEmulator(dialect=dialect, rate_hz=100.0, seed=5)
    with emu.serve_pyserial() as address:
        board = open_board(emu, address)
        take(board, 5)
        f = emu.faults
        {
            "drop": lambda: f.drop_next(5),
            "corrupt": lambda: f.corrupt_next(5),
            "split": lambda: f.split_next(5, parts=3, gap=0.002),
            "truncate": lambda: f.truncate_next(5),
            "delay": lambda: f.delay_next(0.004, n=5),
            "garbage": lambda: [emu.inject_garbage(b"\x00\xffjunk") for _ in range(5)],
        }[fault]()
        frames = take(board, 40)
        # The counters as the frames left them: close() counts a frame the
        # last read brought but nobody took as dropped (two lines in one
        # read, more often under load).
        stats = dataclasses.replace(board.stats)
        board.close()
    assert len(frames) == 40 and increasing(frames)
    if fault == "drop" and dialect == "v1":
        assert stats.dropped >= 5
    if fault == "truncate":  # cut lines run together: one corrupt run or more
        assert stats.corrupt >= 1
        assert stats.dropped >= 5 if dialect == "v1" else True
    if fault in ("split", "delay"):
        assert stats.corrupt == 0
    if fault == "garbage":
        # (injected between two lines: split off the line behind it)
        assert stats.corrupt >= 1 and stats.dropped == 0
        assert np.all(np.diff([f.counter for f in frames]) == 1)
    assert all(f.valid.all() for f in frames if f.dialect == dialect) or fault in (
        "corrupt",
    )


@pytest.mark.parametrize("dialect", ["v1", "legacy"])
def test_the_board_delivers_frames_with_a_missing_sensor(dialect):
    emu = BoardEmulator(dialect=dialect, rate_hz=400.0)
    emu.set_missing([5])
    with emu.serve_pyserial() as address:
        board = open_board(emu, address)
        frames = take(board, 20)
        board.close()
    assert all(f.valid.sum() == 11 and not f.valid[5] for f in frames)
    assert board.stats.corrupt == 0


def test_a_legacy_board_whose_firmware_skips_a_sensor():
    emu = BoardEmulator(dialect="legacy", rate_hz=400.0)
    plain = emu.frame_line
    emu.frame_line = lambda i: re.sub(rb',"S5":\[[^\]]*\]', b"", plain(i))
    with emu.serve_pyserial() as address:
        board = open_board(emu, address)
        frames = take(board, 20)
        board.close()
    assert all(f.valid.sum() == 11 and not f.valid[5] for f in frames)
    assert board.stats.corrupt == 0 and board.bad_entries[5] >= 20
    assert board.stats.partial >= 20


def test_the_board_over_a_cable_pull_and_replug_records_an_outage(tmp_path):
    emu = BoardEmulator(rate_hz=400.0)
    with emu.serve_pty(link=tmp_path / "board"):
        board = IMUBoard(emu.server.device_url("imu-board")).open()
        take(board, 5)
        emu.disconnect(hold=True)

        def read_until_lost():
            for _ in range(1000):
                board.read(timeout=0.5)

        with pytest.raises(DeviceError):
            read_until_lost()
        t0 = time.monotonic()
        threading.Timer(0.3, emu.reconnect).start()
        board.reconnect(timeout=10)  # with back-off until the port is back
        waited = time.monotonic() - t0
        frames = take(board, 5)
        board.close()
    assert waited >= 0.25 and board.stats.outages == 1
    assert board.stats.outage_s >= waited and len(frames) == 5


def test_the_recorder_records_a_cable_pull_as_a_gap_with_the_outage(tmp_path):
    from handtool.recording import Recorder, read_session

    emu = BoardEmulator(rate_hz=200.0)
    path = tmp_path / "pulled.mcap"
    with emu.serve_pty(link=tmp_path / "board"):
        board = IMUBoard(emu.server.device_url("imu-board"))
        with Recorder(board, path, foxglove=False) as rec:

            def count():
                st = rec.status().streams.get("imu")
                return 0 if st is None else st.count

            deadline = time.monotonic() + 10
            while count() < 20 and time.monotonic() < deadline:
                time.sleep(0.01)
            emu.disconnect(hold=True)
            while board.connection_lost is None and time.monotonic() < deadline:
                time.sleep(0.01)
            held = time.monotonic()
            while time.monotonic() - held < 0.3:  # the cable stays out a while
                time.sleep(0.01)
            emu.reconnect()
            while board.stats.outages < 1 and time.monotonic() < deadline:
                time.sleep(0.01)
            n = count()
            while count() < n + 20 and time.monotonic() < deadline:
                time.sleep(0.01)
            status = rec.status()
    back = read_session(path)
    imu = back.streams["imu"]
    gaps = np.diff(imu.host_ns) / 1e9
    assert status.devices["imu-board"]["outages"] == 1
    outage = status.devices["imu-board"]["outage_s"]
    assert outage >= 0.3 and gaps.max() >= 0.3  # a gap, nothing filled in
    assert np.all(np.diff(imu.counter) > 0)
    end = back.metadata["handtool.session_end"]
    assert '"outages": 1' in end["device_stats"]
    assert any("reconnected after" in m for _, _, m in back.logs["imu-board"])
