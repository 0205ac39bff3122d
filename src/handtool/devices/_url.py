"""Device URLs: ``<plugin>[+<transport>]://<target>[?key=value&...]``."""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from typing import Any
from urllib.parse import parse_qsl

__all__ = ["TRANSPORTS", "DeviceURL", "parse_device_url"]

#: serial: a local port path; tcp: host:port; pyserial: any pyserial URL
#: (``loop://``, ``socket://host:port``, ``handtool://<emulator>``).
TRANSPORTS = ("serial", "tcp", "pyserial")

_URL_RE = re.compile(
    r"^(?P<scheme>[A-Za-z][A-Za-z0-9_.-]*(?:\+[A-Za-z]+)?)://(?P<rest>.*)$"
)


@dataclass(frozen=True)
class DeviceURL:
    """A parsed device URL.

    Parameters
    ----------
    plugin : str
        Registry name of the device plugin, e.g. ``"polaris"``.
    transport : {"serial", "tcp", "pyserial"}
        How to reach it.
    target : str
        Port path (serial), ``host:port`` (tcp) or the pyserial URL.
    options : dict
        Query parameters, values converted to int/float/bool when they look
        like one.
    raw : str
        The URL as given.
    query : dict of str to str
        The query parameters as written, before conversion, for options a
        driver reads its own way (``reply_options=0801`` is hexadecimal).

    Examples
    --------
    >>> u = parse_device_url("imu-board:///dev/ttyACM0?baud=230400")
    >>> u.plugin, u.transport, u.target, u.options
    ('imu-board', 'serial', '/dev/ttyACM0', {'baud': 230400})
    >>> parse_device_url("polaris+tcp://127.0.0.1:8765").target
    '127.0.0.1:8765'
    >>> parse_device_url("polaris+pyserial://socket://127.0.0.1:9000").target
    'socket://127.0.0.1:9000'
    >>> u = parse_device_url("polaris:///dev/ttyUSB0?reply_options=0801")
    >>> u.options["reply_options"], u.query["reply_options"]
    (801, '0801')
    """

    plugin: str
    transport: str
    target: str
    options: dict[str, Any] = field(default_factory=dict)
    raw: str = ""
    query: dict[str, str] = field(default_factory=dict)

    @property
    def host_port(self) -> tuple[str, int]:
        """``(host, port)`` of a tcp URL."""
        host, _, port = self.target.rpartition(":")
        if not host or not port.isdigit():
            raise ValueError(
                f"device URL {self.raw!r} needs host:port after '://', "
                f"e.g. '{self.plugin}+tcp://127.0.0.1:8765'."
            )
        return host.strip("[]"), int(port)


def _convert(value: str) -> Any:
    low = value.lower()
    if low in ("true", "yes", "on"):
        return True
    if low in ("false", "no", "off"):
        return False
    for kind in (int, float):
        try:
            return kind(value)
        except ValueError:
            pass
    return value


def parse_device_url(url: str) -> DeviceURL:
    """Split a device URL into plugin, transport, target and options.

    Parameters
    ----------
    url : str
        ``plugin:///dev/port?opt=value``, ``plugin+tcp://host:port`` or
        ``plugin+pyserial://<pyserial url>``. For ``+pyserial`` everything
        after ``://`` is handed to pyserial as it is, query included.

    Returns
    -------
    DeviceURL

    Raises
    ------
    ValueError
        If the URL has no ``scheme://`` or names an unknown transport.
    """
    if not isinstance(url, str):
        raise TypeError(f"device URL must be a str, got {type(url).__name__}.")
    m = _URL_RE.match(url)
    if m is None:
        raise ValueError(
            f"device URL {url!r} is not of the form '<plugin>://<port>', e.g. "
            "'imu-board:///dev/ttyACM0' or 'polaris+tcp://127.0.0.1:8765'."
        )
    scheme, rest = m.group("scheme"), m.group("rest")
    plugin, _, transport = scheme.partition("+")
    transport = transport.lower() or "serial"
    if transport not in TRANSPORTS:
        raise ValueError(
            f"device URL {url!r} names transport {transport!r}; known transports "
            f"are {list(TRANSPORTS)!r}."
        )
    if transport == "pyserial":
        return DeviceURL(plugin, transport, rest, {}, url)
    target, _, text = rest.partition("?")
    query = dict(parse_qsl(text, keep_blank_values=True))
    options = {k: _convert(v) for k, v in query.items()}
    if not target:
        raise ValueError(f"device URL {url!r} names no port or address after '://'.")
    return DeviceURL(plugin, transport, target, options, url, query)
