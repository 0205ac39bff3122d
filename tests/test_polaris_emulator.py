"""The Polaris emulator as a CAPI state machine, over real byte streams."""

from __future__ import annotations

import time

import numpy as np
import pytest
import serial
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from handtool.devices.polaris import PolarisEmulator, synthetic_rom
from handtool.devices.polaris._codec import hex_chunks
from handtool.devices.polaris.codec import (
    ReplyReader,
    encode_command,
    parse_bx,
    parse_phsr,
    parse_tx,
)
from handtool.timeseries import Stream


class Client:
    """A bare CAPI client: writes commands, returns replies (CRC checked)."""

    def __init__(self, port):
        self.port = port
        self.reader = ReplyReader()

    def raw(self, data: bytes, timeout=1.0):
        self.port.write(data)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            got = self.reader.feed(self.port.read(max(1, self.port.in_waiting)))
            if got:
                return got[0]
        return None

    def __call__(self, name, params="", *, crc=True):
        reply = self.raw(encode_command(name, params, crc=crc))
        assert reply is not None, f"no reply to {name}"
        return reply.payload if not reply.binary else reply

    def setup(self, roms=("wrist", "tool"), *, start=True):
        assert self("INIT") == b"OKAY"
        handles = []
        for name in roms:
            h = self("PHRQ", "*********1****").decode()
            for addr, data in hex_chunks(synthetic_rom(name)):
                assert self("PVWR", f"{h}{addr:04X}{data}") == b"OKAY"
            assert self("PINIT", h) == b"OKAY"
            assert self("PENA", f"{h}D") == b"OKAY"
            handles.append(int(h, 16))
        if start:
            assert self("TSTART") == b"OKAY"
        return handles


def static_poses(**bodies):
    """A one-sample stream: body -> (quaternion, translation) or None (NaN)."""
    fields = {}
    for name, pose in bodies.items():
        q, p = pose if pose is not None else ([np.nan] * 4, [np.nan] * 3)
        fields[f"{name}/quaternion"] = [q]
        fields[f"{name}/translation"] = [p]
        fields[f"{name}/error"] = [0.25]
    return Stream(name="polaris", host_ns=[0], counter=[0], fields=fields)


@pytest.fixture
def client():
    emu = PolarisEmulator(
        poses=static_poses(
            wrist=([1, 0, 0, 0], [1, 2, 3]), tool=([0, 1, 0, 0], [4, 5, 6])
        ),
        reset_delay=0.0,
    )
    with emu.serve_pyserial() as address:
        port = serial.serial_for_url(address, timeout=0.05)
        yield Client(port), emu
        port.close()


def test_both_command_syntaxes_and_crc_on_every_reply(client):
    c, _ = client
    assert c("INIT") == b"OKAY"
    assert c("INIT", crc=False) == b"OKAY"
    assert c.raw(b"BEEP 1\r").payload == b"1"
    assert c.raw(b"INIT:0000\r").payload == b"ERROR04"  # wrong CRC
    assert c.raw(b"INIT:\r").payload == b"ERROR04"  # no CRC after a colon
    assert c.raw(b"FOO:" + b"1234\r").payload == b"ERROR04"
    assert c("FOO") == b"ERROR01"
    assert c.raw(b"\xff\xfe\r").payload == b"ERROR01"
    assert c.reader.corrupt == 0  # every reply had a good CRC


def test_commands_need_init_and_the_right_mode(client):
    c, _ = client
    assert c("PHRQ", "*********1****") == b"ERROR10"
    assert c("VER", "0").startswith(b"Polaris")
    c.setup(start=False)
    assert c("BX", "0801") == b"ERROR0C"  # before TSTART
    assert c("TX", "0801") == b"ERROR0C"
    assert c("TSTART") == b"OKAY"
    assert c("PHRQ", "*********1****") == b"ERROR0C"  # setup-only while tracking
    assert c("TSTART") == b"ERROR0C"
    assert c("TSTOP") == b"OKAY"
    assert c("TSTOP") == b"ERROR0C"


def test_handles_rom_upload_and_errors(client):
    c, emu = client
    assert c("INIT") == b"OKAY"
    h = c("PHRQ", "*********1****").decode()
    assert h == "0A"
    assert c("PINIT", h) == b"ERROR0D"  # no ROM yet
    assert c("PENA", f"{h}D") == b"ERROR0E"  # not initialised
    assert c("PVWR", f"{h}0001" + "00" * 64) == b"ERROR23"  # unaligned
    assert c("PVWR", f"{h}0800" + "00" * 64) == b"ERROR23"  # past 0x07C0
    assert c("PVWR", f"{h}0000" + "00" * 10) == b"ERROR07"
    assert c("PVWR", "7F0000" + "00" * 64) == b"ERROR08"
    for addr, data in hex_chunks(synthetic_rom("tool")):
        assert c("PVWR", f"{h}{addr:04X}{data}") == b"OKAY"
    assert parse_phsr(c("PHSR", "02")) == [(0x0A, 0x001)]
    assert c("PINIT", h) == b"OKAY"
    assert parse_phsr(c("PHSR", "03")) == [(0x0A, 0x011)]
    assert c("PENA", f"{h}X") == b"ERROR09"
    assert c("PENA", f"{h}D") == b"OKAY"
    assert parse_phsr(c("PHSR", "04")) == [(0x0A, 0x031)]
    assert emu.handles[0x0A].body == "tool"  # named from the ROM content
    assert c("PHF", "0A") == b"OKAY"
    assert c("PHF", "0A") == b"ERROR08"


def test_handles_run_out():
    emu = PolarisEmulator(max_handles=2)
    with emu.serve_pyserial() as address:
        c = Client(serial.serial_for_url(address, timeout=0.05))
        c("INIT")
        assert c("PHRQ", "*********1****") == b"0A"
        assert c("PHRQ", "*********1****") == b"0B"
        assert c("PHRQ", "*********1****") == b"ERROR2D"


def test_unnamed_roms_take_bodies_in_upload_order(client):
    c, emu = client
    assert c("INIT") == b"OKAY"
    for _ in range(3):
        h = c("PHRQ", "*********1****").decode()
        c("PVWR", f"{h}0000" + "00" * 64)
        c("PINIT", h)
    assert [emu.handles[h].body for h in (0x0A, 0x0B, 0x0C)] == ["tool", "wrist", None]


def test_bx_and_tx_report_the_stream_poses(client):
    c, emu = client
    wrist, tool = c.setup()
    bx = parse_bx(c("BX", "0801").payload)
    by = {t.handle: t for t in bx.tools}
    assert by[wrist].quaternion == (1, 0, 0, 0) and by[wrist].translation == (1, 2, 3)
    assert by[tool].quaternion == (0, 1, 0, 0) and by[tool].translation == (4, 5, 6)
    assert by[tool].port_status == 0x31 and by[tool].error == pytest.approx(0.25)
    tx = parse_tx(c("TX", "0801"))
    assert {t.handle: t.translation for t in tx.tools} == {
        wrist: (1, 2, 3),
        tool: (4, 5, 6),
    }
    emu.occluded.add("tool")
    states = {t.handle: t.state for t in parse_bx(c("BX", "0801").payload).tools}
    assert states == {wrist: "ok", tool: "missing"}
    assert c("PDIS", f"{tool:02X}") == b"ERROR0C"  # while tracking
    c("TSTOP")
    c("PDIS", f"{tool:02X}")
    c("TSTART")
    states = {t.handle: t.state for t in parse_tx(c("TX", "0801")).tools}
    assert states == {wrist: "ok", tool: "disabled"}
    assert c("BX", "0004") == b"ERROR23"  # options this emulator does not produce


def test_nan_in_the_stream_is_missing():
    emu = PolarisEmulator(
        poses=static_poses(wrist=([1, 0, 0, 0], [0, 0, 0]), tool=None)
    )
    with emu.serve_pyserial() as address:
        c = Client(serial.serial_for_url(address, timeout=0.05))
        wrist, tool = c.setup()
        states = {t.handle: t.state for t in parse_bx(c("BX", "0801").payload).tools}
        assert states == {wrist: "ok", tool: "missing"}


def test_frame_counter_runs_at_the_frame_rate_whatever_the_polling(client):
    c, _ = client
    c.setup(start=False)
    c("TSTART", "80")
    t0 = time.monotonic()
    frames = []
    while True:
        asked = time.monotonic()  # the last frame was shown between these two
        frames.append(parse_bx(c("BX", "0801").payload).tools[0].frame)
        answered = time.monotonic()
        if answered - t0 >= 0.2:
            break
    assert len(frames) > 20  # polled much faster than 60 Hz ...
    assert frames == sorted(frames)
    # ... yet 60 frames per second
    assert 60 * (asked - t0) - 2 <= frames[-1] <= 60 * (answered - t0) + 2
    assert len(set(frames)) < len(frames)  # so frames repeat


def test_comm_switches_after_the_okay_and_strict_baud(client):
    c, emu = client
    c("INIT")
    assert c("COMM", "9Z000") == b"ERROR23"
    assert c("COMM", "50000") == b"OKAY"  # answered at 9600
    assert emu.baud == 115200
    assert c.raw(encode_command("VER", "0"), timeout=0.2) is None  # host still at 9600
    assert emu.counters["baud_mismatch"] > 0
    c.port.baudrate = 115200
    assert c("VER", "0").startswith(b"Polaris")


@pytest.mark.parametrize(
    ("params", "reply"),
    [
        ("00000", b"OKAY"),  # 8N1, no handshake
        ("00100", b"OKAY"),  # odd parity
        ("00200", b"OKAY"),  # even parity
        ("01011", b"OKAY"),  # 7 data bits, 2 stop bits, handshake
        ("02000", b"ERROR23"),  # data bits digit 2
        ("00300", b"ERROR23"),  # parity digit 3
        ("00020", b"ERROR23"),  # stop bits digit 2
        ("00002", b"ERROR23"),  # handshake digit 2
        ("0000", b"ERROR23"),  # too short
    ],
)
def test_comm_checks_each_format_digit(client, params, reply):
    c, emu = client
    c("INIT")
    assert c("COMM", params) == reply  # baud digit 0: the rate stays 9600
    assert emu.baud == 9600
    assert c("VER", "0").startswith(b"Polaris")


def test_comm_over_a_pty_is_seen_through_termios():
    emu = PolarisEmulator()
    with emu.serve_pty() as path:
        c = Client(serial.Serial(path, timeout=0.05))
        c("INIT")
        assert c("COMM", "A0000") == b"OKAY"
        c.port.baudrate = 230400
        assert c("VER", "0").startswith(b"Polaris")
        assert emu.settings.baudrate == 230400 == emu.baud
        c.port.close()


def test_break_resets_to_9600_and_answers_reset(client):
    c, emu = client
    c.setup()
    c("COMM", "50000")
    c.port.baudrate = 115200
    c.port.send_break(0.01)
    c.port.baudrate = 9600
    reply = c.raw(b"", timeout=1)
    assert reply.payload == b"RESET"
    assert emu.baud == 9600 and not emu.initialised and emu.handles == {}
    assert c("BX", "0801") == b"ERROR10"


def test_init_leaves_earlier_handles_to_be_freed(client):
    c, _ = client
    c.setup(start=False)
    c("INIT")
    assert parse_phsr(c("PHSR", "01")) == [(0x0A, 0x031), (0x0B, 0x031)]
    c("PHF", "0A")
    c("PHF", "0B")
    assert c("PHSR", "00") == b"00"


def test_injected_error_replies_and_bad_crc(client):
    c, emu = client
    c.setup()
    emu.inject_error("0C", command="BX")
    assert c("TX", "0801")[:2] == b"02"
    assert c("BX", "0801") == b"ERROR0C"
    assert c("BX", "0801").binary
    emu.bad_crc_next(2)
    assert c.raw(encode_command("TX", "0801"), timeout=0.2) is None
    assert c.raw(encode_command("BX", "0801"), timeout=0.2) is None
    assert c.reader.corrupt == 2
    assert c("BX", "0801").binary
    with pytest.raises(ValueError, match="two hex digits"):
        emu.inject_error("XYZ")


def test_disconnect_returns_to_power_on_state():
    emu = PolarisEmulator()
    with emu.serve_pyserial() as address:
        port = serial.serial_for_url(address, timeout=0.05)
        Client(port).setup()
        port.close()
        assert not emu.initialised and emu.handles == {}
    kept = PolarisEmulator(reset_on_disconnect=False)
    with kept.serve_pyserial() as address:
        port = serial.serial_for_url(address, timeout=0.05)
        Client(port).setup()
        port.close()
        assert kept.tracking and len(kept.handles) == 2


def test_from_session_and_bad_poses():
    class Session:
        streams = {"polaris": static_poses(wrist=([1, 0, 0, 0], [0, 0, 0]))}

    assert PolarisEmulator.from_session(Session()).bodies.names == ["wrist"]
    with pytest.raises(ValueError, match="streams"):
        PolarisEmulator.from_session(object())
    with pytest.raises(ValueError, match="quaternion"):
        PolarisEmulator(
            poses=Stream(name="polaris", host_ns=[0], counter=[0], fields={"x": [1]})
        )
    with pytest.raises(ValueError, match="frame_rate"):
        PolarisEmulator(frame_rate=0)


commands = st.one_of(
    st.binary(max_size=40),
    st.sampled_from(
        [
            "INIT",
            "TSTART",
            "TSTOP",
            "BX",
            "TX",
            "PHSR",
            "PHRQ",
            "PENA",
            "PINIT",
            "VER",
            "PVWR",
        ]
    ).flatmap(
        lambda name: st.tuples(
            st.just(name), st.text("0123456789ABCDEF*DSX", max_size=20), st.booleans()
        ).map(lambda t: encode_command(*t[:2], crc=t[2]))
    ),
)


@settings(max_examples=25, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(st.lists(commands, max_size=12))
def test_any_input_gets_only_well_formed_replies(client, inputs):
    c, emu = client
    errors = emu.counters["errors"]
    for data in inputs:
        c.port.write(data.replace(b"\r", b"") + b"\r")
    c.port.timeout = 0.05
    reader = ReplyReader()
    got = reader.feed(c.port.read(100000)) + reader.finish()
    assert reader.corrupt == 0
    assert len(got) == len(inputs)  # one reply per command line
    assert emu.counters["errors"] == errors  # no exception in the emulator
    c.port.write(b"INIT:E3A5\r")  # leave it in a known state
    c.port.read(9)
