"""The device plugin registry: name -> ``"module:Class"``, loaded lazily.

Plugins are found through the entry-point group ``handtool.devices``; the
built-in ones are registered the same way in handtool's own metadata. A
plugin module is imported only when a device of its kind is opened.
"""

from __future__ import annotations

import importlib
import threading
from collections.abc import Mapping
from importlib.metadata import entry_points
from types import MappingProxyType
from typing import Any

from ._base import Device
from ._url import DeviceURL, parse_device_url

__all__ = ["available", "open", "register", "registry", "resolve", "unregister"]

ENTRY_POINT_GROUP = "handtool.devices"

#: handtool's own plugins, as pyproject.toml declares them. Entry points win;
#: these only fill in when the installed metadata predates them (e.g. an
#: editable install made before the entry points were added).
_BUILTIN = {
    "imu-board": "handtool.devices.imu_board:IMUBoard",
    "polaris": "handtool.devices.polaris:Polaris",
}

_lock = threading.Lock()
_targets: dict[str, str | type[Device]] = {}
_loaded: dict[str, type[Device]] = {}
_entry_points_read = False


def _read_entry_points() -> None:
    global _entry_points_read
    with _lock:
        if _entry_points_read:
            return
        for ep in entry_points(group=ENTRY_POINT_GROUP):
            _targets.setdefault(ep.name, ep.value)
        for name, target in _BUILTIN.items():
            _targets.setdefault(name, target)
        _entry_points_read = True


def register(name: str, target: str | type[Device], *, clobber: bool = False) -> None:
    """Register a device plugin under ``name``.

    Parameters
    ----------
    name : str
        The URL scheme that selects it, e.g. ``"my-glove"``.
    target : str or Device subclass
        ``"package.module:ClassName"`` (imported on first use) or the class.
    clobber : bool, default=False
        Replace an existing registration instead of raising.

    Raises
    ------
    ValueError
        If ``name`` is taken and ``clobber`` is false.

    Examples
    --------
    >>> register("example-glove", "handtool.devices._base:Device")
    >>> "example-glove" in available()
    True
    >>> register("example-glove", "other:Glove")
    Traceback (most recent call last):
    ...
    ValueError: device plugin 'example-glove' is already registered ...
    >>> unregister("example-glove")
    """
    _read_entry_points()
    if not isinstance(target, str) and not (
        isinstance(target, type) and issubclass(target, Device)
    ):
        raise TypeError(
            f"target for {name!r} must be 'module:Class' or a Device subclass, "
            f"got {target!r}."
        )
    with _lock:
        if name in _targets and not clobber:
            raise ValueError(
                f"device plugin {name!r} is already registered as "
                f"{_describe(_targets[name])!r}; pass clobber=True to replace it."
            )
        _targets[name] = target
        _loaded.pop(name, None)


def unregister(name: str) -> None:
    """Remove a plugin registration; unknown names are ignored.

    Examples
    --------
    >>> unregister("no-such-plugin")
    """
    _read_entry_points()  # else a later first read would bring the name back
    with _lock:
        _targets.pop(name, None)
        _loaded.pop(name, None)


def _describe(target: str | type) -> str:
    return (
        target
        if isinstance(target, str)
        else f"{target.__module__}:{target.__qualname__}"
    )


def registry() -> Mapping[str, str]:
    """A read-only view: plugin name -> ``"module:Class"``.

    Examples
    --------
    >>> sorted(registry())[:2]
    ['imu-board', 'polaris']
    """
    _read_entry_points()
    with _lock:
        return MappingProxyType({k: _describe(v) for k, v in _targets.items()})


def available() -> list[str]:
    """List the names of the registered device plugins, sorted.

    Examples
    --------
    >>> {"imu-board", "polaris"} <= set(available())
    True
    """
    return sorted(registry())


def resolve(name: str) -> type[Device]:
    """Import and return the driver class registered under ``name``.

    Raises
    ------
    ValueError
        If no plugin has that name; the message lists the known ones.
    ImportError
        If the plugin's module cannot be imported; the message says which
        package to install.
    """
    _read_entry_points()
    with _lock:
        if name in _loaded:
            return _loaded[name]
        target = _targets.get(name)
    if target is None:
        raise ValueError(
            f"unknown device plugin {name!r}; known plugins: {available()!r}. "
            "A third-party plugin must be installed so that it registers in the "
            f"{ENTRY_POINT_GROUP!r} entry-point group."
        )
    if isinstance(target, str):
        module_name, _, attr = target.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as err:
            raise ImportError(
                f"device plugin {name!r} needs the module {module_name!r}, which "
                f"failed to import ({err}); install the package that provides it."
            ) from err
        cls = getattr(module, attr, None)
        if cls is None:
            raise ImportError(
                f"module {module_name!r} has no {attr!r} for plugin {name!r}."
            )
    else:
        cls = target
    if not (isinstance(cls, type) and issubclass(cls, Device)):
        raise TypeError(f"plugin {name!r} resolved to {cls!r}, which is not a Device.")
    with _lock:
        _loaded[name] = cls
    return cls


def open(url: str | DeviceURL, **options: Any) -> Device:
    """Create and open the device a URL names.

    Parameters
    ----------
    url : str or DeviceURL
        ``imu-board:///dev/ttyACM0?baud=230400``, ``polaris:///dev/ttyUSB0``,
        ``polaris+tcp://127.0.0.1:8765`` (Vega), or
        ``<plugin>+pyserial://<pyserial url>`` for in-process tests.
    **options
        Driver options; override the URL's query parameters.

    Returns
    -------
    Device
        The open driver. Close it, or use it as a context manager.

    Raises
    ------
    ValueError
        Unknown plugin (the message lists the known ones) or malformed URL.
    DeviceError
        The device cannot be reached.
    """
    parsed = url if isinstance(url, DeviceURL) else parse_device_url(url)
    cls = resolve(parsed.plugin)
    device = cls(parsed, **options)
    try:
        device.open()
    except BaseException:
        device.close()
        raise
    return device
