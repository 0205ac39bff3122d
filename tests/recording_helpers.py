"""Test data for the recording tests: streams, a stream-replaying Device, checks.

``StreamPlayer`` is a small in-process Device that replays Streams as
frames, for the Recorder's unit tests (the end-to-end tests with the real
drivers and emulators are in ``test_recording_e2e.py``). Not a test module:
the crash-safety tests import it in a child process too.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from handtool.devices import Device, DeviceInfo, Frame
from handtool.exceptions import DeviceError
from handtool.timeseries import Stream


# --------------------------------------------------------------- test data
def make_streams(duration_s: float = 2.0, seed: int = 0) -> dict[str, Stream]:
    """Glove (IMU + HX711) and Polaris streams with gaps and missing tools."""
    rng = np.random.default_rng(seed)
    n = int(duration_s * 100)
    t = np.arange(n) / 100.0
    rv = 0.4 * np.sin(
        2 * np.pi * 0.5 * t[:, None, None] + rng.uniform(0, 6, (1, 12, 3))
    )
    q = Rotation.from_rotvec(rv.reshape(-1, 3)).as_quat(scalar_first=True)
    q = (np.round(q.reshape(n, 12, 4) * 2**14) / 2**14).astype(np.float64)
    valid = np.ones((n, 12), bool)
    valid[n // 2 : n // 2 + 5, 7] = False
    imu = Stream(
        name="imu",
        host_ns=(t * 1e9).astype(np.int64) + 5_000_000,
        counter=np.arange(n),
        fields={
            "quaternion": q,
            "calibration": np.full((n, 12, 4), 3, np.uint8),
            "valid": valid,
            "device_time_us": np.arange(n, dtype=np.int64) * 10_000 + 123,
        },
    )
    m = int(duration_s * 10)
    hx = Stream(
        name="hx711",
        host_ns=(np.arange(m) * 1e8).astype(np.int64) + 7_000_000,
        counter=np.arange(m) + 40,
        fields={"counts": rng.integers(-(2**23), 2**23, m).astype(np.int32)},
    )
    k = int(duration_s * 60)
    tp = np.arange(k) / 60.0
    fields: dict[str, Any] = {}
    for i, tool in enumerate(("wrist", "tool")):
        qq = Rotation.from_rotvec(np.c_[0.2 * np.sin(tp + i), 0.1 * tp, 0 * tp])
        trans = np.c_[10 * tp, 5 * tp + i, -1500 + 0 * tp]
        quat = qq.as_quat(scalar_first=True)
        err = np.full(k, 0.2)
        status = np.full(k, 0x31, np.uint32)
        if tool == "tool":  # an occlusion
            gap = slice(k // 3, k // 3 + 12)
            quat[gap] = np.nan
            trans[gap] = np.nan
            err[gap] = np.nan
            status[gap] = 0x11
        fields[f"{tool}/quaternion"] = quat
        fields[f"{tool}/translation"] = trans
        fields[f"{tool}/error"] = err
        fields[f"{tool}/status"] = status
    pol = Stream(
        name="polaris",
        host_ns=(tp * 1e9).astype(np.int64) + 9_000_000,
        counter=np.arange(k) + 1000,
        fields=fields,
    )
    return {"imu": imu, "hx711": hx, "polaris": pol}


@dataclass(frozen=True, slots=True)
class PlayerFrame(Frame):
    records: dict[str, tuple[int, dict[str, Any]]] = field(default_factory=dict)

    def stream_records(self) -> dict[str, tuple[int, dict[str, Any]]]:
        return self.records


class StreamPlayer(Device):
    """Test-only device: replays streams as frames, in time order.

    ``speed`` scales the original timing (``None``: as fast as read);
    ``corrupt_every`` logs a corrupt record every n frames; ``fail_at``
    raises DeviceError once at that frame, as an unplugged cable does.
    """

    plugin = "player"

    def __init__(
        self,
        streams: dict[str, Stream],
        *,
        speed: float | None = None,
        corrupt_every: int = 0,
        fail_at: int | None = None,
        loop: bool = False,
    ) -> None:
        super().__init__("player://test")
        rows = []
        for name, s in streams.items():
            rows += [(int(s.host_ns[i]), name, i) for i in range(len(s))]
        rows.sort()
        self.rows, self.streams = rows, streams
        self.speed, self.corrupt_every, self.fail_at, self.loop = (
            speed,
            corrupt_every,
            fail_at,
            loop,
        )
        self.delivered: list[tuple[int, str, int]] = []  # (host_ns, stream, i)
        self._i = 0
        self._t0 = 0

    def info(self) -> DeviceInfo:
        return DeviceInfo("player", "player://test", "fw 1.2.3", {"rate_hz": 100})

    def _connect(self) -> None:
        self._t0 = time.monotonic_ns()

    def _disconnect(self) -> None:
        pass

    def _read_frame(self, timeout: float | None) -> Frame | None:
        if self._i >= len(self.rows):
            if not self.loop:
                time.sleep(min(timeout or 0.0, 0.01))
                return None
            self._i = 0
        if self.fail_at is not None and len(self.delivered) == self.fail_at:
            self.fail_at = None
            raise DeviceError("player unplugged")
        t, name, i = self.rows[self._i]
        if self.speed is not None:
            due = self._t0 + (t - self.rows[0][0]) / self.speed
            wait = (due - time.monotonic_ns()) / 1e9
            if wait > (timeout or 0.0):
                time.sleep(timeout or 0.0)
                return None
            if wait > 0:
                time.sleep(wait)
        self._i += 1
        s = self.streams[name]
        host = time.monotonic_ns()
        self.delivered.append((host, name, i))
        if self.corrupt_every and len(self.delivered) % self.corrupt_every == 0:
            self._record_corrupt(b"\x00garbage" + bytes([i % 256]), "test garbage")
        fields = {k: v[i] for k, v in s.fields.items()}
        return PlayerFrame(host, int(s.counter[i]), {name: (int(s.counter[i]), fields)})


def assert_same_stream(a: Stream, b: Stream) -> None:
    assert len(a) == len(b)
    np.testing.assert_array_equal(a.host_ns, b.host_ns)
    np.testing.assert_array_equal(a.counter, b.counter)
    assert set(a.fields) == set(b.fields)
    for k in a.fields:
        assert a[k].dtype == b[k].dtype, k
        np.testing.assert_array_equal(a[k], b[k], err_msg=k)


def validate_json(value: Any, schema: dict[str, Any], where: str = "$") -> None:
    """Tiny JSON Schema check: types, required keys, array lengths."""
    types = schema.get("type")
    if types is not None:
        types = [types] if isinstance(types, str) else types
        ok = {
            "object": isinstance(value, dict),
            "array": isinstance(value, list),
            "string": isinstance(value, str),
            "integer": isinstance(value, int) and not isinstance(value, bool),
            "number": isinstance(value, int | float) and not isinstance(value, bool),
            "boolean": isinstance(value, bool),
            "null": value is None,
        }
        assert any(ok[t] for t in types), f"{where}: {value!r} is not {types}"
    if isinstance(value, dict):
        for key in schema.get("required", []):
            assert key in value, f"{where}: missing {key!r}"
        for key, sub in schema.get("properties", {}).items():
            if key in value:
                validate_json(value[key], sub, f"{where}.{key}")
    if isinstance(value, list) and "items" in schema:
        if "minItems" in schema:
            assert schema["minItems"] <= len(value) <= schema["maxItems"], where
        for i, item in enumerate(value):
            validate_json(item, schema["items"], f"{where}[{i}]")


def compose(transforms: list[dict[str, Any]], frame: str) -> np.ndarray:
    """Position of ``frame``'s origin in ``world`` from FrameTransforms."""
    by_child = {t["child_frame_id"]: t for t in transforms}
    point = np.zeros(3)
    while frame != "world":
        t = by_child[frame]
        r = t["rotation"]
        rot = Rotation.from_quat([r["x"], r["y"], r["z"], r["w"]])
        tr = t["translation"]
        point = rot.apply(point) + np.array([tr["x"], tr["y"], tr["z"]])
        frame = t["parent_frame_id"]
    return point
