"""The Polaris driver against the emulator, over pty, TCP and pyserial URLs."""

from __future__ import annotations

import itertools
import re
import time
import traceback
import warnings

import numpy as np
import pytest

import handtool.devices
from device_helpers import close_while_iterating
from handtool.devices.polaris import (
    Polaris,
    PolarisEmulator,
    PolarisWarning,
    synthetic_rom,
)
from handtool.exceptions import DeviceError, ProtocolError
from handtool.timeseries import Stream

FAST = {"init_delay": 0, "comm_delay": 0.005}
WRIST = ([1.0, 0.0, 0.0, 0.0], [10.0, -20.0, -1000.0])
TOOL = ([0.5, 0.5, -0.5, 0.5], [40.0, 5.5, -950.25])


def static_poses(**bodies):
    fields = {}
    for name, pose in bodies.items():
        q, p = pose if pose is not None else ([np.nan] * 4, [np.nan] * 3)
        fields[f"{name}/quaternion"] = [q]
        fields[f"{name}/translation"] = [p]
        fields[f"{name}/error"] = [0.2]
    return Stream(name="polaris", host_ns=[0], counter=[0], fields=fields)


def make_emulator(**kw):
    kw.setdefault("poses", static_poses(wrist=WRIST, tool=TOOL))
    kw.setdefault("reset_delay", 0.0)
    return PolarisEmulator(**kw)


@pytest.fixture
def tools(tmp_path):
    paths = {}
    for name in ("wrist", "tool"):
        path = tmp_path / f"{name}.rom"
        path.write_bytes(synthetic_rom(name))
        paths[name] = str(path)
    return paths


@pytest.mark.parametrize("transport", ["pty", "tcp", "pyserial"])
def test_full_session_over_each_transport(transport, tools):
    emu = make_emulator()
    with emu.serve(transport):
        url = emu.server.device_url("polaris")
        with handtool.devices.open(url, tools=tools, **FAST) as dev:
            frames = [dev.read() for _ in range(4)]
            info = dev.info()
            baud = emu.baud
        assert not dev.is_open
    counters = [f.counter for f in frames]
    assert counters == sorted(set(counters))
    for f in frames:
        assert list(f.tools) == ["wrist", "tool"]
        np.testing.assert_allclose(f["wrist"].quaternion, WRIST[0])
        np.testing.assert_allclose(f["tool"].translation, TOOL[1], rtol=1e-6)
        assert f["tool"].visible and f["tool"].status == 0x31
    serial_line = transport != "tcp"
    assert info.firmware == "Polaris Spectra Rev 010"
    assert info.config["poll"] == "bx"
    assert info.config["baud"] == (115200 if serial_line else None)
    assert baud == (115200 if serial_line else 9600)
    names = [c.split(":")[0] for c in emu.commands]
    want = ["INIT", "VER", *(["COMM"] if serial_line else []), "PHSR", "PHRQ"]
    assert names[: len(want)] == want
    assert (
        names.count("PVWR") == 4
        and names.count("PINIT") == 2
        and names.count("PENA") == 2
    )
    assert names.index("TSTART") < names.index("BX") and names[-1] == "TSTOP"
    assert dev.stats.received == 4 and dev.stats.corrupt == 0


def test_rom_images_arrive_intact(tools):
    emu = make_emulator()
    with (
        emu.serve_pyserial() as address,
        Polaris(f"polaris+pyserial://{address}", tools=tools, **FAST) as dev,
    ):
        for name, handle in dev.handles.items():
            rom = synthetic_rom(name)
            assert bytes(emu.handles[handle].rom[: len(rom)]) == rom
            assert emu.handles[handle].body == name


@pytest.mark.parametrize(
    ("firmware", "poll", "mode"),
    [
        ("Polaris Spectra Rev 007", "auto", "tx"),
        ("Polaris Vega 008", "auto", "tx"),
        ("Polaris Spectra Rev 010", "auto", "bx"),
        ("Polaris Spectra Rev 010", "tx", "tx"),
        ("Polaris Spectra Rev 007", "bx", "bx"),
    ],
)
def test_tx_fallback(firmware, poll, mode, tools):
    emu = make_emulator(firmware=firmware)
    with emu.serve_pyserial() as address:
        with Polaris(
            f"polaris+pyserial://{address}", tools=tools, poll=poll, **FAST
        ) as dev:
            frame = dev.read()
            assert dev.mode == mode
        np.testing.assert_allclose(frame["tool"].quaternion, TOOL[0], atol=1e-4)
    assert any(c.startswith(mode.upper() + ":0801") for c in emu.commands)


def test_commands_without_crc(tools):
    emu = make_emulator()
    with (
        emu.serve_pyserial() as address,
        Polaris(f"polaris+pyserial://{address}", tools=tools, crc=False, **FAST) as dev,
    ):
        assert dev.read() is not None
    assert "INIT" in emu.commands and "BX 0801" in emu.commands


def test_missing_tool_is_nan_with_its_status(tools):
    emu = make_emulator()
    emu.occluded.add("tool")
    with (
        emu.serve_pyserial() as address,
        Polaris(f"polaris+pyserial://{address}", tools=tools, **FAST) as dev,
    ):
        frame = dev.read()
    tool = frame["tool"]
    assert tool.state == "missing" and not tool.visible and tool.status == 0x31
    assert (
        np.isnan(tool.quaternion).all()
        and np.isnan(tool.translation).all()
        and np.isnan(tool.error)
    )
    name, (counter, fields) = next(iter(frame.stream_records().items()))
    assert name == "polaris" and counter == frame.counter
    assert set(fields) == {
        f"{t}/{k}"
        for t in ("wrist", "tool")
        for k in ("quaternion", "translation", "error", "status")
    }
    assert np.isnan(fields["tool/quaternion"]).all()
    assert fields["wrist/status"].dtype == np.uint32 and fields[
        "wrist/quaternion"
    ].shape == (4,)
    with pytest.raises(KeyError, match="tools"):
        frame["nope"]


def test_polling_faster_than_the_camera_gives_each_frame_once(tools):
    emu = make_emulator()
    with (
        emu.serve_pyserial() as address,
        Polaris(
            f"polaris+pyserial://{address}", tools=tools, frame_rate=600, **FAST
        ) as dev,
    ):
        frames = [dev.read() for _ in range(6)]
        # Polled at 600 Hz, the camera runs at 60: the repeats are the
        # driver's own early polls, not duplicates the device sent.
        assert dev.early_polls > 0 and dev.stats.duplicates == 0
    counters = [f.counter for f in frames]
    assert all(b > a for a, b in itertools.pairwise(counters))


@pytest.mark.parametrize("transport", ["tcp", "pty"])
def test_a_wait_for_bytes_ends_when_asked_not_at_a_read_slice(transport, tools):
    """Polls are paced by these waits: one that ran on to the end of a 5 ms
    read slice sent each poll up to 5 ms late, so polls stopped locking on
    just after the camera's frames and the receipt times of the frames
    spread over a whole frame period (a recorded clock then read tens of
    ppm of drift that is not there)."""
    emu = make_emulator()
    with emu.serve(transport):
        url = emu.server.device_url("polaris")
        with Polaris(url, tools=tools, **FAST) as dev:
            wait = 0.0124  # 2.5 read slices: a slice-bound read takes 15 ms
            took = []
            for _ in range(20):  # the best of 20: load only makes one longer
                t0 = time.monotonic()
                assert dev._read_some(wait) == b""  # nothing polled, none due
                took.append(time.monotonic() - t0)
    assert wait - 0.0005 <= min(took) < wait + 0.0015, took


def test_read_nowait_never_waits_for_a_reply(tools):
    emu = make_emulator()
    with (
        emu.serve_pyserial() as address,
        Polaris(f"polaris+pyserial://{address}", tools=tools, **FAST) as dev,
    ):
        got = []
        deadline = time.monotonic() + 2
        while time.monotonic() < deadline:
            frame = dev.read_nowait()
            if frame is not None:
                got.append(frame)
                if len(got) == 3:
                    break
        assert len(got) == 3


def test_error_reply_raises_with_code_then_polling_goes_on(tools):
    emu = make_emulator()
    with (
        emu.serve_pyserial() as address,
        Polaris(f"polaris+pyserial://{address}", tools=tools, **FAST) as dev,
    ):
        emu.inject_error("F1", command="BX")
        with pytest.raises(ProtocolError, match="infrared") as info:
            dev.read()
        assert info.value.code == "F1"
        assert dev.read() is not None
        emu.inject_error("F1", command="BX", n=50)
        t0 = time.monotonic()  # before both: the back-off starts at the first error
        with pytest.raises(ProtocolError):
            dev.read()
        with pytest.raises(ProtocolError):
            dev.read()  # the repeat waits about a frame: no busy polling
        assert time.monotonic() - t0 >= 1 / 60 - 1e-3


def test_error_during_open_names_the_command(tools):
    emu = make_emulator()
    emu.inject_error("2D", command="PHRQ", n=3)  # on every try
    with emu.serve_pyserial() as address:
        dev = Polaris(f"polaris+pyserial://{address}", tools=tools, **FAST)
        with pytest.raises(ProtocolError, match="PHRQ") as info:
            dev.open()
        assert info.value.code == "2D" and not dev.is_open
        assert not emu.server.connected  # the port was released


def test_warning_reply(tools):
    emu = make_emulator()
    emu.inject_reply("WARNING02", command="PENA")
    with emu.serve_pyserial() as address:
        dev = Polaris(f"polaris+pyserial://{address}", tools=tools, **FAST)
        with pytest.warns(PolarisWarning, match="geometry"):
            dev.open()
        assert dev.read() is not None
        assert "geometry" in dev.info().config["warnings"][0]
        dev.close()


def test_bad_crc_is_counted_and_polling_goes_on(tools):
    emu = make_emulator()
    with (
        emu.serve_pyserial() as address,
        Polaris(f"polaris+pyserial://{address}", tools=tools, **FAST) as dev,
    ):
        emu.bad_crc_next(2)
        assert dev.read() is not None
        assert dev.stats.corrupt == 2
        assert all("CRC" in r.reason for r in dev.corrupt_log)


def test_dropped_and_split_replies(tools):
    emu = make_emulator(seed=1)
    with (
        emu.serve_pyserial() as address,
        Polaris(
            f"polaris+pyserial://{address}", tools=tools, reply_timeout=0.1, **FAST
        ) as dev,
    ):
        emu.faults.drop_next()
        assert dev.read() is not None
        assert dev.stats.timeouts == 1 and dev.stats.corrupt == 0  # nothing came
        emu.faults.split_next(3, parts=4, gap=0.003)
        frames = [dev.read() for _ in range(3)]
        assert None not in frames and dev.stats.corrupt == 0
        emu.faults.corrupt_next()
        assert dev.read() is not None
        assert dev.stats.corrupt >= 1


def test_a_stalled_driver_thread_does_not_cut_a_reply_short(tools, monkeypatch):
    # The rest of a split reply arrives while the driver is busy (a slow parse,
    # a GC pause): the quiet time it then sees is its own, not the line's.
    emu = make_emulator(seed=1)
    with (
        emu.serve_pyserial() as address,
        Polaris(f"polaris+pyserial://{address}", tools=tools, **FAST) as dev,
    ):
        feed = dev._reader.feed
        stalls = []

        def slow_feed(data):
            if data and not stalls:
                stalls.append(data)
                time.sleep(0.08)  # longer than the driver's idle gap
            return feed(data)

        monkeypatch.setattr(dev._reader, "feed", slow_feed)
        emu.faults.split_next(1, parts=2, gap=0.005)
        frame = dev.read(timeout=2)
        assert stalls and frame is not None
        assert dev.stats.corrupt == 0, [r.reason for r in dev.corrupt_log]


def test_a_silent_device_counts_as_lost(tools):
    emu = make_emulator()
    with emu.serve_pyserial() as address:
        dev = Polaris(
            f"polaris+pyserial://{address}", tools=tools, reply_timeout=0.05, **FAST
        )
        dev.open()
        emu.faults.drop_rate = 1.0
        with pytest.raises(DeviceError, match="without a reply"):
            dev.read(timeout=2)
        emu.faults.clear()
        dev.close()


@pytest.mark.parametrize("transport", ["pty", "tcp", "pyserial"])
def test_unplug_mid_stream_then_reconnect(transport, tools, tmp_path):
    emu = make_emulator()
    options = {"link": str(tmp_path / "ttyPOL")} if transport == "pty" else {}
    with emu.serve(transport, **options):
        dev = handtool.devices.open(
            emu.server.device_url("polaris"), tools=tools, reply_timeout=0.2, **FAST
        )
        kept = [dev.read() for _ in range(3)]
        emu.disconnect(hold=True)

        def read_until_lost():
            for _ in range(10):
                kept.append(dev.read())

        with pytest.raises(DeviceError, match="reconnect"):
            read_until_lost()
        errors = []
        for _ in range(3):
            with pytest.raises(DeviceError, match="lost") as info:
                dev.read()  # stays lost until asked
            errors.append(info.value)
        # A new error each time, chained to the first: no traceback that
        # grows with every call.
        assert len({id(e) for e in errors}) == 3
        assert len({id(e.__cause__) for e in errors}) == 1
        depths = {len(traceback.extract_tb(e.__traceback__)) for e in errors}
        assert len(depths) == 1
        assert len(kept) >= 3 and dev.stats.received == len(kept)
        emu.reconnect()
        dev.reconnect()
        assert dev.stats.reconnects == 1
        assert dev.read() is not None
        assert dev.stats.received == len(kept) + 1
        dev.close()


def test_stale_handles_are_freed(tools):
    emu = make_emulator(reset_on_disconnect=False)
    with emu.serve_tcp():
        url = emu.server.device_url("polaris")
        handtool.devices.open(url, tools=tools, **FAST).close()
        emu.commands.clear()
        with handtool.devices.open(url, tools=tools, **FAST) as dev:
            assert dev.read() is not None
    assert "PHF:0A" in " ".join(emu.commands) and "PHF:0B" in " ".join(emu.commands)
    assert sorted(emu.handles) == [0x0A, 0x0B]


def test_break_reset_when_asked(tools):
    emu = make_emulator()
    with (
        emu.serve_pyserial() as address,
        Polaris(
            f"polaris+pyserial://{address}",
            tools=tools,
            reset=True,
            break_duration=0.01,
            **FAST,
        ) as dev,
    ):
        assert dev.read() is not None
    assert emu.counters["breaks"] == 1 and emu.counters["resets"] == 1


def test_auto_reset_recovers_a_device_left_at_another_baud(tools):
    emu = make_emulator(reset_on_disconnect=False)
    opts = {"tools": tools, "init_timeout": 0.1, "break_duration": 0.01, **FAST}
    with emu.serve_pyserial() as address:
        Polaris(f"polaris+pyserial://{address}", baud=230400, **opts).open().close()
        # Left at 230400; the next host looks at 9600 and its own 115200.
        assert emu.baud == 230400
        with Polaris(f"polaris+pyserial://{address}", **opts) as dev:
            assert dev.read() is not None
    assert emu.counters["baud_mismatch"] > 0 and emu.counters["breaks"] == 1


def test_a_device_left_at_the_working_rate_is_found_there_without_a_break(tools):
    emu = make_emulator(reset_on_disconnect=False)  # a cable pulled, not power
    opts = {"tools": tools, "init_timeout": 0.1, **FAST}
    with emu.serve_pty() as path:  # a pty cannot carry a break anyway
        Polaris(f"polaris://{path}", **opts).open().close()
        assert emu.baud == 115200
        with Polaris(f"polaris://{path}", **opts) as dev:
            assert dev.read() is not None
    assert emu.counters["breaks"] == 0


def test_a_pty_cannot_carry_the_break(tools):
    emu = make_emulator(reset_on_disconnect=False)
    opts = {
        "tools": tools,
        "init_timeout": 0.1,
        "reset_timeout": 0.2,
        "break_duration": 0.01,
        **FAST,
    }
    with emu.serve_pty() as path:
        Polaris(f"polaris://{path}", baud=230400, **opts).open().close()
        dev = Polaris(f"polaris://{path}", **opts)
        with pytest.raises(DeviceError, match="cannot carry a break"):
            dev.open()


def test_nonexistent_port_gives_the_checklist(tools):
    with pytest.raises(DeviceError, match="dialout") as info:
        handtool.devices.open("polaris:///dev/ttyNO_SUCH_PORT", tools=tools)
    assert isinstance(info.value, OSError)
    with pytest.raises(DeviceError, match="address"):
        handtool.devices.open("polaris+tcp://127.0.0.1:1", tools=tools)


def test_bx_with_passive_strays(tools):
    emu = make_emulator()
    with (
        emu.serve_pyserial() as address,
        Polaris(
            f"polaris+pyserial://{address}", tools=tools, reply_options=0x1801, **FAST
        ) as dev,
    ):
        assert dev.read()["wrist"].visible
    assert any(c.startswith("BX:1801") for c in emu.commands)


def test_tools_from_a_url(tools):
    emu = make_emulator()
    spec = ",".join(f"{k}={v}" for k, v in tools.items())
    with (
        emu.serve_pyserial() as address,
        handtool.devices.open(
            f"polaris+pyserial://{address}", tools=spec, **FAST
        ) as dev,
    ):
        assert list(dev.read().tools) == ["wrist", "tool"]
    dev = Polaris(f"polaris:///dev/ttyUSB0?tools={spec}&poll=tx&baud=57600")
    assert (dev.poll, dev.baud, list(dev.tools)) == ("tx", 57600, ["wrist", "tool"])


def test_constructor_checks(tools, tmp_path):
    url = "polaris:///dev/ttyUSB0"
    with pytest.raises(ValueError, match="needs tools"):
        Polaris(url)
    with pytest.raises(ValueError, match=r"unknown Polaris option\(s\) \['colour'\]"):
        Polaris(url + "?colour=red", tools=tools)
    with pytest.raises(ValueError, match="baud=12345 must be one of"):
        Polaris(url, tools=tools, baud=12345)
    with pytest.raises(ValueError, match="'/'"):
        Polaris(url, tools={"a/b": b"x"})
    with pytest.raises(ValueError, match="poll"):
        Polaris(url, tools=tools, poll="gx")
    with pytest.raises(ValueError, match="tracking|priority"):
        Polaris(url, tools=tools, priority="Q")
    with pytest.raises(FileNotFoundError, match="'wrist'"):
        Polaris(url, tools={"wrist": tmp_path / "missing.rom"})
    with pytest.raises(ValueError, match="1 to 1024"):
        Polaris(url, tools={"wrist": bytes(2000)})
    with pytest.raises(ValueError, match="0x1801"):
        Polaris(url, tools=tools, poll="tx", reply_options=0x1801)
    dev = Polaris(url, tools=tools)
    assert not dev.is_open and dev.info().firmware == ""
    with pytest.raises(DeviceError, match="not open"):
        dev.read()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        dev.close()


def test_options_are_checked_and_named(tools):
    url = "polaris:///dev/ttyUSB0"
    assert Polaris(url + "?reply_options=0801", tools=tools).reply_options == 0x0801
    assert Polaris(url + "?reply_options=0x1801", tools=tools).reply_options == 0x1801
    assert Polaris(url, tools=tools, reply_options="0801").reply_options == 0x0801
    assert Polaris(url, tools=tools, reply_options=0x0001).reply_options == 1
    # A keyword wins over the URL, as for every option.
    dev = Polaris(url + "?reply_options=0001", tools=tools, reply_options=0x0801)
    assert dev.reply_options == 0x0801
    with pytest.raises(ValueError, match="0x1801"):
        Polaris(url + "?reply_options=1801&poll=tx", tools=tools)
    with pytest.raises(ValueError, match="reply_options='zz'.*hex"):
        Polaris(url + "?reply_options=zz", tools=tools)
    for bad in (0, -2):
        with pytest.raises(ValueError, match=f"max_timeouts={bad}"):
            Polaris(url, tools=tools, max_timeouts=bad)
    for bad in (1.5, "three", True):
        with pytest.raises(
            ValueError, match=f"max_timeouts={re.escape(repr(bad))} must be a whole"
        ):
            Polaris(url, tools=tools, max_timeouts=bad)
    with pytest.raises(ValueError, match="max_timeouts='abc' must be a whole number"):
        Polaris(url + "?max_timeouts=abc", tools=tools)
    for bad in (-0.1, "long", float("nan")):
        with pytest.raises(
            ValueError, match="break_duration=.* must be a number of seconds >= 0"
        ):
            Polaris(url, tools=tools, break_duration=bad)
    for bad in (0, "fast"):
        with pytest.raises(ValueError, match=f"frame_rate={bad!r} must be a number"):
            Polaris(url, tools=tools, frame_rate=bad)
    assert Polaris(url, tools=tools, break_duration=0, max_timeouts=1).max_timeouts == 1


def test_close_with_a_poll_in_flight_takes_its_reply_quietly(tools):
    emu = make_emulator()
    with emu.serve_tcp():
        dev = handtool.devices.open(
            emu.server.device_url("polaris"), tools=tools, **FAST
        )
        assert dev.read() is not None
        time.sleep(0.03)  # the next poll is due
        emu.faults.delay_next(0.1)
        assert dev.read_nowait() is None  # polled; the answer is on its way
        time.sleep(0.15)  # ... and waiting in the socket when close() comes
        dev.close()
        assert emu.commands[-1].startswith("TSTOP") and not emu.tracking
    assert dev.stats.corrupt == 0, [r.reason for r in dev.corrupt_log]


@pytest.mark.parametrize("transport", ["pty", "tcp", "pyserial"])
def test_closing_from_another_thread_ends_iteration(transport, tools):
    emu = make_emulator()
    with emu.serve(transport):
        dev = handtool.devices.open(
            emu.server.device_url("polaris"), tools=tools, **FAST
        )
        frames, errors, alive = close_while_iterating(dev, 3)
        assert not alive
        assert errors == [] and len(frames) >= 3
        assert not dev.is_open
        assert emu.commands[-1].startswith("TSTOP")  # closed in order


@pytest.mark.parametrize("seed", [0, 1])
def test_a_faulty_line_never_yields_a_wrong_frame(tools, seed):
    emu = make_emulator(seed=seed)
    with emu.serve_pyserial() as address:
        url = f"polaris+pyserial://{address}"
        with Polaris(
            url, tools=tools, reply_timeout=0.05, max_timeouts=50, **FAST
        ) as dev:
            emu.faults.corrupt_rate, emu.faults.split_rate = 0.2, 0.2
            emu.faults.truncate_rate, emu.faults.drop_rate = 0.05, 0.05
            frames = [dev.read(timeout=2) for _ in range(15)]
    assert None not in frames
    counters = [f.counter for f in frames]
    assert all(b > a for a, b in itertools.pairwise(counters))
    for f in frames:  # every frame that came through is right
        np.testing.assert_allclose(f["wrist"].translation, WRIST[1])
        np.testing.assert_allclose(f["tool"].quaternion, TOOL[0])
    assert dev.stats.corrupt > 0
    assert sum(emu.faults.counts.values()) > 0
    assert emu.counters["errors"] == 0  # every fault was applied, none crashed


def test_the_emulator_plays_a_simulated_session(tools):
    simulate_session = pytest.importorskip("handtool.datasets").simulate_session
    session = simulate_session(duration_s=1.5, static_pose_s=0, random_state=0)
    stream = session.streams["polaris"]
    emu = PolarisEmulator.from_session(session, reset_delay=0.0)
    with (
        emu.serve_pyserial() as address,
        Polaris(f"polaris+pyserial://{address}", tools=tools, **FAST) as dev,
    ):
        frames = [dev.read() for _ in range(10)]
    for f in frames:
        for name in ("wrist", "tool"):
            pose = f[name]
            rows = stream[f"{name}/translation"]
            if pose.visible:  # one of the stream's samples, to float32 precision
                hit = np.all(np.isclose(rows, pose.translation, atol=1e-3), axis=1)
                assert hit.any()
                q = stream[f"{name}/quaternion"][hit][0]
                np.testing.assert_allclose(pose.quaternion, q, atol=1e-6)
                assert pose.status == stream[f"{name}/status"][hit][0]
            else:
                assert pose.state == "missing" and np.isnan(rows).any()
