"""The devices package: registry, URLs and transports."""

from __future__ import annotations

import select
import socket
import subprocess
import sys
import threading
import time

import pytest
import serial

import handtool.devices as devices
from handtool.devices import (
    PORT_CHECKLIST,
    Device,
    DeviceInfo,
    available,
    open_transport,
    parse_device_url,
    register,
    registry,
    resolve,
    unregister,
)
from handtool.devices._emulation import emulator_class
from handtool.devices._transport import _TCPSerial
from handtool.exceptions import DeviceError


class Dummy(Device):
    plugin = "dummy"

    def _connect(self):
        self.connected = True

    def _disconnect(self):
        self.connected = False

    def _read_frame(self, timeout):
        return None

    def info(self):
        return DeviceInfo(self.plugin, self.url.raw)


@pytest.fixture
def dummy():
    register("test-dummy", Dummy)
    yield
    unregister("test-dummy")


def test_builtin_plugins_are_registered():
    assert {"imu-board", "polaris"} <= set(available())
    assert registry()["polaris"] == "handtool.devices.polaris:Polaris"
    with pytest.raises(TypeError):
        registry()["x"] = "y"  # read-only view


def test_unregister_before_anything_else_sticks():
    code = (
        "import handtool.devices as d\n"
        "d.unregister('polaris')\n"
        "assert 'polaris' not in d.available(), d.available()\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_pyserial_handtool_urls_work_without_importing_the_emulators_first():
    code = (
        "import handtool.devices as d\n"
        "from handtool.exceptions import DeviceError\n"
        "try:\n"
        "    d.open_transport(d.parse_device_url('x+pyserial://handtool://none'), baudrate=9600)\n"
        "except DeviceError as e:\n"
        "    assert 'no live emulator' in str(e), e\n"
        "else:\n"
        "    raise SystemExit('opened a handtool:// URL with no emulator behind it')\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_plugins_are_imported_lazily():
    code = (
        "import sys, handtool.devices as d\n"
        "assert 'polaris' in d.available()\n"
        "assert 'handtool.devices.polaris' not in sys.modules\n"
        "d.resolve('polaris')\n"
        "assert 'handtool.devices.polaris' in sys.modules\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)


def test_register_resolve_and_clobber(dummy):
    assert resolve("test-dummy") is Dummy
    with pytest.raises(ValueError, match="already registered .* clobber=True"):
        register("test-dummy", Dummy)
    register("test-dummy", "tests_no_such_module:Thing", clobber=True)
    with pytest.raises(ImportError, match="tests_no_such_module"):
        resolve("test-dummy")
    register("test-dummy", "handtool.devices:NoSuchClass", clobber=True)
    with pytest.raises(ImportError, match="NoSuchClass"):
        resolve("test-dummy")
    register("test-dummy", "handtool.devices:DeviceInfo", clobber=True)
    with pytest.raises(TypeError, match="not a Device"):
        resolve("test-dummy")
    with pytest.raises(TypeError, match="module:Class"):
        register("test-other", 42)


def test_unknown_plugin_lists_the_known_ones():
    with pytest.raises(
        ValueError, match=r"unknown device plugin 'nope'; known plugins: \[.*'polaris'"
    ):
        devices.open("nope:///dev/ttyX")


def test_open_connects_and_merges_options(dummy):
    dev = devices.open("test-dummy:///dev/ttyX?baud=9600&fast=yes", baud=115200)
    assert dev.is_open and dev.connected
    assert dev.options == {"baud": 115200, "fast": True}
    dev.close()
    dev.close()  # twice is fine
    assert not dev.connected
    with pytest.raises(DeviceError, match="not open"):
        dev.read()


def test_reconnect_keeps_counters(dummy):
    dev = devices.open("test-dummy:///dev/ttyX")
    dev.stats.received = 5
    dev.reconnect()
    assert dev.stats.received == 5 and dev.stats.reconnects == 1 and dev.is_open
    dev.close()


@pytest.mark.parametrize(
    ("url", "plugin", "transport", "target", "options"),
    [
        (
            "imu-board:///dev/ttyACM0?baud=230400",
            "imu-board",
            "serial",
            "/dev/ttyACM0",
            {"baud": 230400},
        ),
        ("polaris://COM3", "polaris", "serial", "COM3", {}),
        ("polaris+tcp://127.0.0.1:8765", "polaris", "tcp", "127.0.0.1:8765", {}),
        (
            "polaris+TCP://h:1?x=1.5&y=off&z=abc",
            "polaris",
            "tcp",
            "h:1",
            {"x": 1.5, "y": False, "z": "abc"},
        ),
        (
            "polaris+pyserial://socket://h:9?logging=debug",
            "polaris",
            "pyserial",
            "socket://h:9?logging=debug",
            {},
        ),
        (
            "polaris+pyserial://handtool://polaris-1",
            "polaris",
            "pyserial",
            "handtool://polaris-1",
            {},
        ),
    ],
)
def test_parse_device_url(url, plugin, transport, target, options):
    u = parse_device_url(url)
    assert (u.plugin, u.transport, u.target, u.options, u.raw) == (
        plugin,
        transport,
        target,
        options,
        url,
    )


@pytest.mark.parametrize(
    ("url", "match"),
    [
        ("/dev/ttyUSB0", "not of the form"),
        ("polaris+usb:///dev/x", "transport 'usb'"),
        ("polaris://", "names no port"),
        ("polaris://?baud=1", "names no port"),
    ],
)
def test_bad_urls(url, match):
    with pytest.raises(ValueError, match=match):
        parse_device_url(url)


def test_host_port():
    assert parse_device_url("p+tcp://[::1]:8765").host_port == ("::1", 8765)
    with pytest.raises(ValueError, match="host:port"):
        parse_device_url("p+tcp://localhost").host_port
    with pytest.raises(TypeError):
        parse_device_url(b"polaris://x")


def test_missing_port_gives_the_checklist():
    with pytest.raises(DeviceError) as info:
        open_transport(parse_device_url("x:///dev/ttyNO_SUCH_PORT"), baudrate=9600)
    message = str(info.value)
    assert "'/dev/ttyNO_SUCH_PORT'" in message and PORT_CHECKLIST in message
    assert isinstance(info.value, OSError)


def test_refused_tcp_port_names_the_address():
    sock = socket.socket()
    sock.bind(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    sock.close()
    with pytest.raises(DeviceError, match=f"address '127.0.0.1:{port}'"):
        open_transport(parse_device_url(f"x+tcp://127.0.0.1:{port}"), baudrate=9600)


def test_tcp_transport_counts_waiting_bytes_and_closes_at_once():
    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    port = server.getsockname()[1]

    def serve():
        conn, _ = server.accept()
        conn.sendall(b"0123456789")
        conn.recv(10)
        conn.close()

    thread = threading.Thread(target=serve)
    thread.start()
    link = open_transport(
        parse_device_url(f"x+tcp://127.0.0.1:{port}"), baudrate=9600, timeout=1
    )
    deadline = time.monotonic() + 2
    while link.in_waiting < 10 and time.monotonic() < deadline:
        time.sleep(0.005)
    assert link.in_waiting == 10  # pyserial's own socket:// says 1
    assert link.read(link.in_waiting) == b"0123456789"
    link.write(b"x")
    t0 = time.monotonic()
    link.close()
    assert time.monotonic() - t0 < 0.2  # pyserial's own sleeps 0.3 s
    thread.join(2)
    server.close()


def test_tcp_transport_keeps_what_the_device_sends_on_connect():
    # pyserial's socket:// open flushes the input after connecting; a device
    # that speaks first lost its opening bytes when they beat that flush.
    # The subclass holds open() until the bytes are in, so the race is lost
    # every time.
    class WaitsForTheDevice(_TCPSerial):
        def _reconfigure_port(self):
            select.select([self._socket], [], [], 2)

    server = socket.socket()
    server.bind(("127.0.0.1", 0))
    server.listen(1)

    def serve():
        conn, _ = server.accept()
        conn.sendall(b"$hello\r\n")
        conn.recv(1)
        conn.close()

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    link = WaitsForTheDevice(None, timeout=1)
    link.port = f"socket://127.0.0.1:{server.getsockname()[1]}"
    try:
        link.open()
        assert link.read(9) == b"$hello\r\n"
        link.reset_input_buffer()  # an explicit flush still flushes
        link.write(b"x")
    finally:
        link.close()
        thread.join(2)
        server.close()


def test_pyserial_loop_url():
    link = open_transport(parse_device_url("x+pyserial://loop://"), baudrate=9600)
    link.write(b"abc")
    assert link.read(3) == b"abc"
    link.close()
    with pytest.raises(DeviceError):
        open_transport(parse_device_url("x+pyserial://nosuchscheme://y"), baudrate=9600)
    assert isinstance(serial.serial_for_url("loop://"), serial.SerialBase)


def test_emulator_class(dummy):
    assert emulator_class("polaris").__name__ == "PolarisEmulator"
    with pytest.raises(ValueError, match="ships no emulator"):
        emulator_class("test-dummy")


# --------------------------------------------------------- the public edge
def test_emulator_and_faults_are_public():
    from handtool.devices import _emulation

    assert devices.Emulator is _emulation.Emulator
    assert devices.Faults is _emulation.Faults
    assert {"Emulator", "Faults"} <= set(devices.__all__)


def test_device_packages_export_what_users_need_and_codecs_apart():
    import handtool.devices.imu_board as board
    import handtool.devices.polaris as polaris
    from handtool.devices.imu_board import codec as board_codec
    from handtool.devices.polaris import codec as polaris_codec

    assert "Polaris" in polaris.__all__ and "parse_bx" not in polaris.__all__
    assert len(polaris.__all__) <= 15 and len(board.__all__) <= 12
    assert "IMUBoard" in board.__all__ and "encode_v1_info" not in board.__all__
    assert {"parse_bx", "ReplyReader", "crc16"} <= set(polaris_codec.__all__)
    assert {"decode_line", "encode_v1_frame", "line_crc"} <= set(board_codec.__all__)


def test_drivers_take_explicit_keyword_options():
    import inspect

    from handtool.devices.imu_board import IMUBoard
    from handtool.devices.polaris import Polaris

    for cls, names in (
        (IMUBoard, {"baud", "dialect", "n_sensors", "salvage_truncated"}),
        (Polaris, {"tools", "baud", "setup_tries", "max_in_flight"}),
    ):
        params = inspect.signature(cls).parameters
        assert names <= set(params)
        assert all(params[n].kind is inspect.Parameter.KEYWORD_ONLY for n in names)
        assert not any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values())
    with pytest.raises(TypeError):
        IMUBoard("imu-board:///dev/null", bogus=1)
    with pytest.raises(ValueError, match="unknown imu-board option"):
        IMUBoard("imu-board:///dev/null?bogus=1")  # the URL query is still read
    assert IMUBoard("imu-board:///dev/null?baud=9600").baud == 9600
