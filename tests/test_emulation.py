"""The shared emulator transports: pty, TCP and the in-process pyserial URL."""

from __future__ import annotations

import io
import os
import socket
import struct
import subprocess
import sys
import threading
import time

import pytest
import serial

from handtool.devices import open_transport, parse_device_url
from handtool.devices._emulation import (
    Emulator,
    Faults,
    SerialSettings,
    live_emulators,
    serve_forever,
)
from handtool.exceptions import DeviceError


class Upper(Emulator):
    """Answers every CR-terminated line with the line upper-cased."""

    name = "upper"
    tick_interval = 0.01

    def __init__(self, **kw):
        super().__init__(**kw)
        self.buf = b""
        self.ticks = 0
        self.events: list[object] = []

    def on_bytes(self, data):
        self.buf += data
        while b"\r" in self.buf:
            line, _, self.buf = self.buf.partition(b"\r")
            self.send(line.upper() + b"\r")

    def on_tick(self, now_ns):
        self.ticks += 1

    def on_connect(self):
        self.events.append("connect")

    def on_disconnect(self):
        self.events.append("disconnect")

    def on_settings(self, settings, previous):
        self.events.append(("settings", settings.baudrate, settings.parity))

    def on_break(self, duration):
        self.events.append(("break", round(duration, 2)))


def wait_until(predicate, timeout=2.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return predicate()


def client_url(server):
    return f"socket://{server.address}" if server.transport == "tcp" else server.address


@pytest.fixture(params=["pty", "tcp", "pyserial"])
def served(request):
    emu = Upper(seed=0)
    with emu.serve(request.param) as _:
        yield emu, emu.server


def test_round_trip_and_ticks(served):
    emu, server = served
    port = serial.serial_for_url(client_url(server), baudrate=9600, timeout=2)
    try:
        assert wait_until(lambda: server.connected)
        port.write(b"ab")
        port.write(b"c\rxy\r")
        assert port.read(7) == b"ABC\rXY\r"
    finally:
        port.close()
    assert wait_until(lambda: not server.connected)
    assert emu.events[0] == "connect" and emu.events[-1] == "disconnect"
    assert wait_until(lambda: emu.ticks > 0)
    assert emu.counters["bytes_in"] == 7 and emu.counters["bytes_out"] == 7


@pytest.mark.parametrize("transport", ["pty", "pyserial"])
def test_settings_are_observed(transport):
    emu = Upper()
    with emu.serve(transport) as address:
        port = serial.serial_for_url(address, baudrate=115200, timeout=1, stopbits=2)
        port.baudrate = 19200
        port.write(b"x\r")
        assert port.read(2) == b"X\r"
        port.close()
    assert ("settings", 19200, "N") in emu.events
    assert emu.settings == SerialSettings(baudrate=19200, stopbits=2)


def test_pyserial_shows_parity_a_pty_cannot():
    emu = Upper()
    with emu.serve_pyserial() as address:
        serial.serial_for_url(address, parity="E", bytesize=7).close()
    assert emu.settings == SerialSettings(baudrate=9600, bytesize=7, parity="E")


def test_tcp_shows_no_settings():
    emu = Upper()
    with emu.serve_tcp() as address:
        port = serial.serial_for_url(f"socket://{address}", baudrate=115200, timeout=1)
        port.write(b"q\r")
        assert port.read(2) == b"Q\r"
        port.close()
    assert emu.settings is None
    assert not any(isinstance(e, tuple) for e in emu.events)


def test_break_reaches_the_emulator_over_pyserial():
    emu = Upper()
    with emu.serve_pyserial() as address:
        port = serial.serial_for_url(address, timeout=1)
        port.send_break(0.02)
        port.break_condition = True
        time.sleep(0.03)
        port.break_condition = False
        port.close()
    breaks = [e for e in emu.events if isinstance(e, tuple) and e[0] == "break"]
    assert len(breaks) == 2 and breaks[1][1] >= 0.03
    assert emu.counters["breaks"] == 2


def test_tcp_binds_loopback_and_takes_one_client_at_a_time():
    emu = Upper()
    with emu.serve_tcp() as address:
        host, port_no = address.rsplit(":", 1)
        assert host == "127.0.0.1"
        first = socket.create_connection((host, int(port_no)), timeout=1)
        assert wait_until(lambda: emu.server.connected)
        second = socket.create_connection((host, int(port_no)), timeout=1)
        assert second.recv(10) == b""  # closed at once
        first.sendall(b"ok\r")
        assert first.recv(10) == b"OK\r"
        first.close()
        assert wait_until(lambda: not emu.server.connected)
        third = socket.create_connection((host, int(port_no)), timeout=1)
        third.sendall(b"again\r")
        assert third.recv(10) == b"AGAIN\r"
        third.close()


def test_tcp_takes_a_new_client_while_the_old_ones_close_is_still_unread():
    emu = Upper()
    with emu.serve_tcp() as address:
        host, port_no = address.rsplit(":", 1)
        for _ in range(3):
            first = socket.create_connection((host, int(port_no)), timeout=1)
            assert wait_until(lambda: emu.server.connected)
            # Hold the serving thread (its next tick needs the lock) while the
            # old client closes and a new one connects: it then sees both at once.
            with emu.lock:
                time.sleep(0.03)
                first.close()
                second = socket.create_connection((host, int(port_no)), timeout=1)
                time.sleep(0.03)
            second.sendall(b"hi\r")
            assert second.recv(10) == b"HI\r"
            second.close()
            assert wait_until(lambda: not emu.server.connected)


def _reset_connection(sock):
    """Close a socket with an RST (SO_LINGER 0), as a crashed client does."""
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, struct.pack("ii", 1, 0))
    sock.close()


def test_tcp_serving_survives_a_client_reset_with_output_pending():
    emu = Upper()
    with emu.serve_tcp() as address:
        host, port_no = address.rsplit(":", 1)
        client = socket.create_connection((host, int(port_no)), timeout=1)
        client.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        assert wait_until(lambda: emu.server.connected)
        # Fill the socket until the server holds a backlog it must flush
        # from the serving thread, and queue split and delayed messages too.
        for _ in range(400):
            emu.send_raw(b"x" * 65536)
            if emu.counters["discarded"]:
                break
        assert emu.counters["discarded"] > 0
        emu.faults.split_next(parts=4, gap=0.03)
        emu.send(b"split message\r")
        emu.send_raw(b"delayed\r", delay=0.05)
        time.sleep(0.1)  # the serving thread now waits to write
        _reset_connection(client)
        assert wait_until(lambda: not emu.server.connected)
        time.sleep(0.15)  # the delayed pieces come due with nobody there
        again = socket.create_connection((host, int(port_no)), timeout=1)
        assert wait_until(lambda: emu.server.connected)
        again.sendall(b"still here\r")
        assert again.recv(20) == b"STILL HERE\r"
        again.close()
    assert emu.counters["errors"] == 0


def _open_fds():
    return len(os.listdir("/proc/self/fd"))


@pytest.mark.skipif(not os.path.isdir("/proc/self/fd"), reason="needs /proc")
def test_a_server_that_fails_to_start_leaks_no_descriptors(tmp_path):
    with Upper().serve_tcp() as busy, Upper().serve_pyserial(name="taken-name"):
        port_no = int(busy.rsplit(":", 1)[1])
        before = _open_fds()
        for _ in range(10):
            emu = Upper()
            with pytest.raises(OSError, match="in use"):
                emu.serve_tcp(port_no)
            assert emu.server is None
        link = tmp_path / "no-such-dir" / "ttyEMU"
        for _ in range(5):
            with pytest.raises(FileNotFoundError):
                Upper().serve_pty(link=link)
        for _ in range(5):
            with pytest.raises(ValueError, match="already serves"):
                Upper().serve_pyserial(name="taken-name")
        assert _open_fds() == before


def test_fault_injection_over_a_real_stream(served):
    emu, server = served
    # A long timeout where bytes are due (a busy machine may be slow to relay
    # them), a short one only where nothing must come.
    port = serial.serial_for_url(client_url(server), timeout=1)

    def nothing_more():
        port.timeout = 0.15
        try:
            return port.read(5) == b""
        finally:
            port.timeout = 1

    try:
        assert wait_until(lambda: server.connected)
        emu.faults.drop_next()
        port.write(b"lost\r")
        assert nothing_more()
        emu.faults.split_next(parts=3, gap=0.02)
        port.write(b"abcdef\r")
        assert port.read(1) == b"A"
        assert port.read(6) == b"BCDEF\r"
        emu.faults.corrupt_next()
        port.write(b"hello\r")
        got = port.read(6)
        assert len(got) == 6 and got != b"HELLO\r"
        emu.faults.truncate_next(keep=0.5)
        port.write(b"abcd\r")
        assert port.read(2) == b"AB" and nothing_more()
        emu.faults.delay_next(0.1)
        t0 = time.monotonic()
        port.write(b"late\r")
        assert port.read(5) == b"LATE\r"
        assert time.monotonic() - t0 >= 0.09
    finally:
        port.close()
    assert emu.faults.counts == {
        "drop": 1,
        "corrupt": 1,
        "split": 1,
        "truncate": 1,
        "delay": 1,
    }


def test_fault_rates_are_seeded():
    def pattern(seed):
        f = Faults(seed=seed)
        f.drop_rate = 0.5
        return [bool(f.apply(b"x")) for _ in range(40)]

    assert pattern(3) == pattern(3)
    assert 5 < sum(pattern(3)) < 35
    with pytest.raises(ValueError, match="keep"):
        Faults().truncate_next(keep=1.5)


def _readable_error(port):
    """Read until the unplugged port raises; return the exception."""
    deadline = time.monotonic() + 2
    while time.monotonic() < deadline:
        try:
            port.write(b"ping\r")
            port.read(100)
        except (serial.SerialException, OSError) as err:
            return err
    return None


@pytest.mark.parametrize("transport", ["pty", "tcp", "pyserial"])
def test_disconnect_and_reconnect(transport, tmp_path):
    emu = Upper()
    options = {"link": str(tmp_path / "ttyEMU")} if transport == "pty" else {}
    with emu.serve(transport, **options) as address:
        url = f"socket://{address}" if transport == "tcp" else address
        port = serial.serial_for_url(url, timeout=0.2)
        assert wait_until(lambda: emu.server.connected)
        emu.disconnect(hold=True)
        assert _readable_error(port) is not None
        port.close()
        if transport != "tcp":
            with pytest.raises((serial.SerialException, OSError)):
                serial.serial_for_url(url, timeout=0.2)
        emu.reconnect()
        port = serial.serial_for_url(url, timeout=1)
        assert wait_until(lambda: emu.server.connected)
        port.write(b"back\r")
        assert port.read(5) == b"BACK\r"
        port.close()
    assert emu.counters["disconnects"] >= 2
    if transport == "pty":
        assert not os.path.lexists(options["link"])  # stop() removes the link


@pytest.mark.parametrize("transport", ["pty", "tcp", "pyserial"])
def test_a_delayed_reply_dies_with_the_client_that_left(transport):
    emu = Upper()
    with emu.serve(transport) as address:
        url = f"socket://{address}" if transport == "tcp" else address
        first = serial.serial_for_url(url, timeout=1)
        assert wait_until(lambda: emu.server.connected)
        emu.faults.delay_next(1.0)  # long enough to leave before it is due
        first.write(b"late\r")
        assert wait_until(lambda: emu.server._heap)  # the reply waits its turn
        first.close()
        assert wait_until(lambda: not emu.server.connected)
        second = serial.serial_for_url(url, timeout=1.2)
        try:
            assert wait_until(lambda: emu.server.connected)
            second.write(b"now\r")
            assert second.read(100) == b"NOW\r"  # and never the first's LATE
        finally:
            second.close()
    assert emu.counters["discarded"] >= len(b"LATE\r")


def test_pty_output_is_discarded_while_nobody_listens():
    emu = Upper()
    with emu.serve_pty() as path:
        emu.send_raw(b"stale" * 10)
        assert wait_until(lambda: emu.counters["discarded"] == 50)
        port = serial.Serial(path, timeout=0.2)
        assert wait_until(lambda: emu.server.connected)
        emu.send_raw(b"fresh")
        assert port.read(100) == b"fresh"
        port.close()


def test_pyserial_url_errors_name_the_live_emulators():
    emu = Upper()
    with emu.serve_pyserial(name="named-one"):
        assert live_emulators() == {"named-one": "Upper"}
        with pytest.raises(serial.SerialException, match="named-one"):
            serial.serial_for_url("handtool://nobody")
        with pytest.raises(DeviceError, match="nobody"):
            open_transport(
                parse_device_url("x+pyserial://handtool://nobody"), baudrate=9600
            )
        first = serial.serial_for_url("handtool://named-one")
        with pytest.raises(serial.SerialException, match="already open"):
            serial.serial_for_url("handtool://named-one")
        first.close()
        with pytest.raises(ValueError, match="already serves"):
            Upper().serve_pyserial(name="named-one")
    assert live_emulators() == {}


def test_one_transport_at_a_time():
    emu = Upper()
    with emu.serve_pyserial(), pytest.raises(RuntimeError, match="already serving"):
        emu.serve_tcp()
    with pytest.raises(ValueError, match="transport"):
        emu.serve("usb")


def test_device_url():
    emu = Upper()
    with emu.serve_tcp() as address:
        assert emu.server.device_url("polaris") == f"polaris+tcp://{address}"
    with emu.serve_pyserial(name="u1"):
        assert (
            emu.server.device_url("imu-board") == "imu-board+pyserial://handtool://u1"
        )


def test_hook_errors_are_counted_and_serving_goes_on(capsys):
    class Broken(Upper):
        def on_bytes(self, data):
            if b"boom" in data:
                raise RuntimeError("boom")
            super().on_bytes(data)

    emu = Broken()
    with emu.serve_pyserial() as address:
        port = serial.serial_for_url(address, timeout=1)
        port.write(b"boom\r")
        port.write(b"fine\r")
        assert port.read(5) == b"FINE\r"
        port.close()
    assert emu.counters["errors"] == 1
    assert "RuntimeError: boom" in capsys.readouterr().err


def test_serve_forever_prints_the_address_first():
    emu = Upper()
    out = io.StringIO()
    stop = threading.Event()
    thread = threading.Thread(
        target=serve_forever, args=(emu, "tcp"), kwargs={"file": out, "stop": stop}
    )
    thread.start()
    assert wait_until(lambda: out.getvalue().endswith("\n"))
    address = out.getvalue().splitlines()[0]
    port = serial.serial_for_url(f"socket://{address}", timeout=1)
    port.write(b"cli\r")
    assert port.read(4) == b"CLI\r"
    port.close()
    stop.set()
    thread.join(2)
    assert not thread.is_alive() and emu.server is None


def test_serve_forever_in_a_process_stops_on_sigint():
    code = (
        "from handtool.devices._emulation import Emulator, serve_forever\n"
        "class E(Emulator):\n"
        "    def on_bytes(self, data): self.send(data)\n"
        "raise SystemExit(serve_forever(E(), 'pty'))\n"
    )
    proc = subprocess.Popen(
        [sys.executable, "-c", code], stdout=subprocess.PIPE, text=True
    )
    try:
        path = proc.stdout.readline().strip()
        assert os.path.exists(path)
        port = serial.Serial(path, timeout=1)
        port.write(b"echo")
        assert port.read(4) == b"echo"
        port.close()
        proc.send_signal(2)
        assert proc.wait(30) == 0  # a loaded machine may take seconds to wind down
    finally:
        proc.kill()
