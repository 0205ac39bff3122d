"""Calibrations of the glove board: the tool's jaw gauge and the glove's static pose.

Jaw
    The needle holder's strain gauges give HX711 counts that change with the
    jaw angle. :func:`fit_jaw_calibration` takes counts recorded at known
    angles (e.g. 0, 10, 20 and 30 degrees), keeps a tare (the counts at the
    rest angle) and fits a monotone curve through the median counts of each
    angle (PCHIP: exact at the calibration points, monotone between them,
    not forced to be linear). :meth:`JawCalibration.apply` turns counts into
    degrees, vectorised; :meth:`JawCalibration.tare` re-zeroes it when the
    bridge has drifted between sessions.

Static pose
    With the hand flat, fingers extended and together and the wrist
    neutral, every joint should read zero. :func:`fit_static_pose` averages
    each sensor's quaternions over the capture with
    :meth:`scipy.spatial.transform.Rotation.mean` (never component-wise) and
    checks that the hand held still; the result's
    :attr:`StaticPose.reference` is the ``static_pose`` that
    :class:`handtool.preprocessing.JointAngles` takes.

Both are saved to and loaded from small JSON files, and have functions the
command line calls with an open board (:func:`calibrate_jaw`,
:func:`capture_static_pose`). Quaternions are (w, x, y, z), scalar first.
"""

from __future__ import annotations

import datetime as _dt
import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import PchipInterpolator
from scipy.spatial.transform import Rotation

from .exceptions import CalibrationError
from .hand import HandModel, default_hand_model

__all__ = [
    "JawCalibration",
    "StaticPose",
    "calibrate_jaw",
    "capture_frames",
    "capture_hx711",
    "capture_static_pose",
    "fit_jaw_calibration",
    "fit_static_pose",
]

_HX_MIN, _HX_MAX = -(1 << 23), (1 << 23) - 1
_JAW_KIND, _POSE_KIND, _FILE_VERSION = (
    "handtool.jaw_calibration",
    "handtool.static_pose",
    1,
)


def _now() -> str:
    return _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")


# ====================================================================== jaw
@dataclass(frozen=True)
class JawCalibration:
    """HX711 counts -> jaw angle in degrees.

    Build one with :func:`fit_jaw_calibration` (or :func:`calibrate_jaw`
    from an open board) rather than by hand.

    Parameters
    ----------
    angles : tuple of float
        The calibration angles in degrees, increasing.
    counts : tuple of float
        Median raw counts at each angle.
    offset : float
        The tare: counts at ``tare_angle``. :meth:`apply` works on
        ``counts - offset``, so re-taring shifts the whole curve.
    tare_angle : float
        The angle the tare is taken at (the jaw at rest).
    extrapolate : {"clip", "linear"}, default="clip"
        Outside the calibrated counts: hold the end angles, or continue
        along the end slopes.
    spread : tuple of float, default=()
        Standard deviation of the counts at each angle (noise).
    n_samples : tuple of int, default=()
        Samples behind each median.
    created : str, default=""
        ISO 8601 UTC time of the fit (metadata).
    meta : dict, default={}
        Anything worth keeping (board info, operator...).

    Examples
    --------
    >>> counts = [1000, 1010, 4000, 4020, 6000, 6030, 7000, 7010]
    >>> angles = [0, 0, 10, 10, 20, 20, 30, 30]
    >>> jaw = fit_jaw_calibration(counts, angles)
    >>> jaw.apply([1005, 4010, 6015, 7005]).round(6)
    array([ 0., 10., 20., 30.])
    >>> float(jaw.apply(5000)) > 10, float(jaw.apply(9000))
    (True, 30.0)
    >>> round(float(jaw.tare([1105, 1105]).apply(4110)), 6)
    10.0
    """

    angles: tuple[float, ...]
    counts: tuple[float, ...]
    offset: float
    tare_angle: float
    extrapolate: str = "clip"
    spread: tuple[float, ...] = ()
    n_samples: tuple[int, ...] = ()
    created: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        angles = np.asarray(self.angles, dtype=np.float64)
        counts = np.asarray(self.counts, dtype=np.float64)
        if angles.ndim != 1 or angles.shape != counts.shape or angles.size < 2:
            raise CalibrationError(
                f"a jaw calibration needs at least 2 angles with one count each; got "
                f"angles={self.angles!r} and counts={self.counts!r}."
            )
        if not (np.isfinite(angles).all() and np.isfinite(counts).all()):
            raise CalibrationError("jaw calibration angles and counts must be finite.")
        if np.any(np.diff(angles) <= 0):
            raise CalibrationError(
                f"angles={self.angles!r} must be strictly increasing."
            )
        steps = np.diff(counts)
        if not (np.all(steps > 0) or np.all(steps < 0)):
            raise CalibrationError(
                f"the median counts {np.round(counts, 1).tolist()!r} at angles "
                f"{angles.tolist()!r} are not monotone: the gauge must move one way as "
                "the jaw opens. Check its wiring and mounting, and repeat the capture."
            )
        if self.extrapolate not in ("clip", "linear"):
            raise CalibrationError(
                f"extrapolate={self.extrapolate!r} must be 'clip' or 'linear'."
            )
        if not np.isfinite(self.offset):
            raise CalibrationError(f"offset={self.offset!r} must be finite.")
        if float(self.tare_angle) not in set(angles.tolist()):
            raise CalibrationError(
                f"tare_angle={self.tare_angle!r} is not one of the angles {angles.tolist()!r}."
            )

    @cached_property
    def _curve(
        self,
    ) -> tuple[PchipInterpolator, NDArray[np.float64], NDArray[np.float64]]:
        angles = np.asarray(self.angles, dtype=np.float64)
        delta = np.asarray(self.counts, dtype=np.float64)
        delta = delta - delta[angles.tolist().index(float(self.tare_angle))]
        order = np.argsort(delta)
        x, y = delta[order], angles[order]
        curve = PchipInterpolator(x, y, extrapolate=False)
        slopes = curve.derivative()(x[[0, -1]])
        return curve, np.array([x[0], x[-1], y[0], y[-1]]), slopes

    def apply(self, counts: ArrayLike) -> NDArray[np.float64]:
        """Jaw angle in degrees for raw HX711 counts.

        Parameters
        ----------
        counts : array-like of any shape
            Raw counts; NaN stays NaN.

        Returns
        -------
        angle : ndarray of float64, same shape
        """
        x = np.asarray(counts, dtype=np.float64) - float(self.offset)
        curve, (x0, x1, y0, y1), (s0, s1) = self._curve
        out = np.asarray(curve(x), dtype=np.float64)
        low, high = x < x0, x > x1
        if self.extrapolate == "clip":
            out = np.where(low, y0, np.where(high, y1, out))
        else:
            out = np.where(
                low, y0 + s0 * (x - x0), np.where(high, y1 + s1 * (x - x1), out)
            )
        return out

    __call__ = apply

    def tare(self, counts: ArrayLike) -> JawCalibration:
        """A copy re-zeroed on counts recorded with the jaw at ``tare_angle``.

        Parameters
        ----------
        counts : array-like of shape (n,)
            Raw counts at the rest angle; their median is the new offset.

        Returns
        -------
        JawCalibration
        """
        c = _check_counts(counts, "counts")
        return JawCalibration(
            angles=self.angles,
            counts=self.counts,
            offset=float(np.median(c)),
            tare_angle=self.tare_angle,
            extrapolate=self.extrapolate,
            spread=self.spread,
            n_samples=self.n_samples,
            created=self.created,
            meta={
                **self.meta,
                "retared": _now(),
                "previous_offset": float(self.offset),
            },
        )

    # ------------------------------------------------------------ files
    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (see :meth:`save`)."""
        return {
            "kind": _JAW_KIND,
            "version": _FILE_VERSION,
            "angles_deg": list(map(float, self.angles)),
            "counts": list(map(float, self.counts)),
            "offset": float(self.offset),
            "tare_angle_deg": float(self.tare_angle),
            "extrapolate": self.extrapolate,
            "spread": list(map(float, self.spread)),
            "n_samples": list(map(int, self.n_samples)),
            "created": self.created,
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> JawCalibration:
        """Rebuild from :meth:`to_dict` output; CalibrationError if malformed."""
        _check_kind(data, _JAW_KIND)
        try:
            return cls(
                angles=tuple(float(a) for a in data["angles_deg"]),
                counts=tuple(float(c) for c in data["counts"]),
                offset=float(data["offset"]),
                tare_angle=float(data["tare_angle_deg"]),
                extrapolate=str(data.get("extrapolate", "clip")),
                spread=tuple(float(s) for s in data.get("spread", ())),
                n_samples=tuple(int(n) for n in data.get("n_samples", ())),
                created=str(data.get("created", "")),
                meta=dict(data.get("meta", {})),
            )
        except (KeyError, TypeError, ValueError) as err:
            if isinstance(err, CalibrationError):
                raise
            raise CalibrationError(f"malformed jaw calibration: {err!r}") from err

    def save(self, path: str | Path) -> Path:
        """Write the calibration as JSON; returns the path."""
        return _save(self.to_dict(), path)

    @classmethod
    def load(cls, path: str | Path) -> JawCalibration:
        """Read a calibration written by :meth:`save`.

        Raises
        ------
        CalibrationError
            If the file is not a jaw calibration or is damaged.
        """
        return _load(cls.from_dict, path)


def _check_counts(counts: ArrayLike, name: str) -> NDArray[np.float64]:
    c = np.asarray(counts, dtype=np.float64).ravel()
    if c.size == 0:
        raise CalibrationError(f"{name} is empty; record some HX711 samples first.")
    if not np.isfinite(c).all():
        raise CalibrationError(f"{name} contains NaN or infinity.")
    saturated = (c <= _HX_MIN) | (c >= _HX_MAX)
    if saturated.any():
        raise CalibrationError(
            f"{name} has {int(saturated.sum())} saturated HX711 sample(s) "
            f"(e.g. {c[saturated][0]:.0f}); the bridge is outside the ADC's range: "
            "check the gauge wiring or use a lower gain."
        )
    return c


def fit_jaw_calibration(
    counts: ArrayLike,
    angles: ArrayLike,
    *,
    tare_angle: float | None = None,
    extrapolate: str = "clip",
    meta: dict[str, Any] | None = None,
) -> JawCalibration:
    """Fit HX711 counts recorded at known jaw angles.

    Parameters
    ----------
    counts : array-like of shape (n_samples,)
        Raw HX711 counts.
    angles : array-like of shape (n_samples,)
        The known jaw angle in degrees of each sample (e.g. 0, 10, 20, 30,
        repeated for the samples taken at each).
    tare_angle : float, optional
        The rest angle the tare is taken at; default the smallest angle.
    extrapolate : {"clip", "linear"}, default="clip"
        See :class:`JawCalibration`.
    meta : dict, optional
        Stored with the calibration.

    Returns
    -------
    JawCalibration

    Raises
    ------
    CalibrationError
        Lengths differ, fewer than two angles, NaN or saturated counts,
        counts not monotone in angle, or two angles whose counts are closer
        than their noise (the gauge does not respond).

    Examples
    --------
    >>> jaw = fit_jaw_calibration([500, 900, 1700], [0, 15, 30])
    >>> jaw.apply([500, 1700]).tolist()
    [0.0, 30.0]
    >>> fit_jaw_calibration([500, 400, 1700], [0, 15, 30])
    Traceback (most recent call last):
    ...
    handtool.exceptions.CalibrationError: the median counts [500.0, 400.0, 1700.0] ...
    """
    c = _check_counts(counts, "counts")
    a = np.asarray(angles, dtype=np.float64).ravel()
    if a.shape != c.shape:
        raise CalibrationError(
            f"counts has {c.size} samples but angles has {a.size}; give one angle "
            "per sample."
        )
    if not np.isfinite(a).all():
        raise CalibrationError("angles contains NaN or infinity.")
    levels = np.unique(a)
    if levels.size < 2:
        raise CalibrationError(
            f"angles={levels.tolist()!r}: record counts at two angles at least "
            "(e.g. 0, 10, 20 and 30 degrees)."
        )
    med = np.array([np.median(c[a == v]) for v in levels])
    std = np.array([np.std(c[a == v]) for v in levels])
    n = [int(np.sum(a == v)) for v in levels]
    for i in range(levels.size - 1):
        step, noise = abs(med[i + 1] - med[i]), 2.0 * max(std[i], std[i + 1])
        if 0 < step <= noise:
            raise CalibrationError(
                f"the counts at {levels[i]:g} and {levels[i + 1]:g} deg differ by "
                f"{step:.1f}, within their noise (+-{noise:.1f}): the gauge barely "
                "responds. Check the bridge and the HX711 gain, then repeat."
            )
    tare = float(levels[0]) if tare_angle is None else float(tare_angle)
    if tare not in set(levels.tolist()):
        raise CalibrationError(
            f"tare_angle={tare_angle!r} is not one of the recorded angles "
            f"{levels.tolist()!r}."
        )
    return JawCalibration(
        angles=tuple(levels.tolist()),
        counts=tuple(med.tolist()),
        offset=float(med[levels.tolist().index(tare)]),
        tare_angle=tare,
        extrapolate=extrapolate,
        spread=tuple(std.tolist()),
        n_samples=tuple(n),
        created=_now(),
        meta=dict(meta or {}),
    )


# ============================================================== static pose
@dataclass(frozen=True, eq=False)
class StaticPose:
    """Each sensor's mean orientation in the static pose.

    Parameters
    ----------
    quaternions : ndarray of shape (n_sensors, 4)
        Mean unit quaternions, **(w, x, y, z) scalar first**, w >= 0.
    sensor_names : tuple of str
        Sensor order (the hand model's).
    n_frames : tuple of int
        Valid frames averaged for each sensor.
    spread_deg : tuple of float
        95th percentile of each sensor's angle from its mean during the
        capture: how still the hand was.
    created : str, default=""
        ISO 8601 UTC time of the capture (metadata).
    meta : dict, default={}

    Examples
    --------
    >>> import numpy as np
    >>> q = np.tile([1.0, 0.0, 0.0, 0.0], (50, 12, 1))
    >>> pose = fit_static_pose(q)
    >>> pose.reference.shape, pose.reference[:4].tolist()
    ((48,), [1.0, 0.0, 0.0, 0.0])
    """

    quaternions: NDArray[np.float64]
    sensor_names: tuple[str, ...]
    n_frames: tuple[int, ...] = ()
    spread_deg: tuple[float, ...] = ()
    created: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        q = np.asarray(self.quaternions, dtype=np.float64)
        names = tuple(self.sensor_names)
        if q.ndim != 2 or q.shape != (len(names), 4):
            raise CalibrationError(
                f"quaternions must have shape (n_sensors, 4) = ({len(names)}, 4) for "
                f"sensors {names!r}, got {q.shape!r}."
            )
        norm = np.linalg.norm(q, axis=1)
        if not (np.isfinite(q).all() and np.all(np.abs(norm - 1) < 1e-6)):
            raise CalibrationError(
                "static pose quaternions must be finite unit (w, x, y, z)."
            )
        q = q.copy()
        q.flags.writeable = False
        object.__setattr__(self, "quaternions", q)
        object.__setattr__(self, "sensor_names", names)

    @property
    def reference(self) -> NDArray[np.float64]:
        """The (4 * n_sensors,) row of w-first quaternions for ``JointAngles``."""
        return self.quaternions.reshape(-1).copy()

    def for_model(self, hand_model: HandModel | None = None) -> NDArray[np.float64]:
        """:attr:`reference` in ``hand_model``'s sensor order (checked by name)."""
        model = hand_model or default_hand_model()
        missing = [s for s in model.sensor_names if s not in self.sensor_names]
        if missing:
            raise CalibrationError(
                f"the static pose has no sensors {missing!r} of hand model "
                f"{model.name!r}; it was captured for {list(self.sensor_names)!r}."
            )
        idx = [self.sensor_names.index(s) for s in model.sensor_names]
        return self.quaternions[idx].reshape(-1).copy()

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (see :meth:`save`)."""
        return {
            "kind": _POSE_KIND,
            "version": _FILE_VERSION,
            "quaternion_order": "wxyz",
            "sensor_names": list(self.sensor_names),
            "quaternions": self.quaternions.tolist(),
            "n_frames": list(map(int, self.n_frames)),
            "spread_deg": list(map(float, self.spread_deg)),
            "created": self.created,
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StaticPose:
        """Rebuild from :meth:`to_dict` output; CalibrationError if malformed."""
        _check_kind(data, _POSE_KIND)
        if data.get("quaternion_order", "wxyz") != "wxyz":
            raise CalibrationError(
                f"quaternion_order={data['quaternion_order']!r}; handtool writes 'wxyz'."
            )
        try:
            return cls(
                quaternions=np.asarray(data["quaternions"], dtype=np.float64),
                sensor_names=tuple(str(s) for s in data["sensor_names"]),
                n_frames=tuple(int(n) for n in data.get("n_frames", ())),
                spread_deg=tuple(float(s) for s in data.get("spread_deg", ())),
                created=str(data.get("created", "")),
                meta=dict(data.get("meta", {})),
            )
        except (KeyError, TypeError, ValueError) as err:
            if isinstance(err, CalibrationError):
                raise
            raise CalibrationError(f"malformed static pose: {err!r}") from err

    def save(self, path: str | Path) -> Path:
        """Write the pose as JSON; returns the path."""
        return _save(self.to_dict(), path)

    @classmethod
    def load(cls, path: str | Path) -> StaticPose:
        """Read a pose written by :meth:`save`; CalibrationError if damaged."""
        return _load(cls.from_dict, path)


def fit_static_pose(
    quaternions: ArrayLike,
    valid: ArrayLike | None = None,
    *,
    sensor_names: Sequence[str] | None = None,
    min_frames: int = 10,
    max_spread_deg: float = 5.0,
    meta: dict[str, Any] | None = None,
) -> StaticPose:
    """Average each sensor's orientation over a static-pose capture.

    Parameters
    ----------
    quaternions : array-like of shape (n_frames, n_sensors, 4) or (n_frames, 4 * n_sensors)
        Captured quaternions, **(w, x, y, z) scalar first**, not necessarily
        normalised; NaN rows are ignored like invalid ones.
    valid : array-like of bool, shape (n_frames, n_sensors), optional
        Which samples the board read (``BoardFrame.valid``); default all.
    sensor_names : sequence of str, optional
        Default: the default hand model's sensors.
    min_frames : int, default=10
        Fewest valid frames accepted per sensor.
    max_spread_deg : float, default=5.0
        Largest accepted 95th percentile angle of a sensor from its mean.
    meta : dict, optional

    Returns
    -------
    StaticPose

    Raises
    ------
    CalibrationError
        Wrong shape, a sensor with too few valid frames (not connected?), or
        one that moved more than ``max_spread_deg`` during the capture.
    """
    names = tuple(sensor_names or default_hand_model().sensor_names)
    q = np.asarray(quaternions, dtype=np.float64)
    if q.ndim == 2 and q.shape[1] == 4 * len(names):
        q = q.reshape(q.shape[0], len(names), 4)
    if q.ndim != 3 or q.shape[1:] != (len(names), 4):
        raise CalibrationError(
            f"quaternions must have shape (n_frames, {len(names)}, 4) or "
            f"(n_frames, {4 * len(names)}), got {q.shape!r}."
        )
    ok = np.isfinite(q).all(axis=2) & (np.linalg.norm(np.nan_to_num(q), axis=2) > 0.5)
    if valid is not None:
        v = np.asarray(valid, dtype=bool)
        if v.shape != ok.shape:
            raise CalibrationError(
                f"valid must have shape {ok.shape!r}, got {v.shape!r}."
            )
        ok &= v
    means, counts, spreads = [], [], []
    for i, name in enumerate(names):
        rows = q[ok[:, i], i]
        if len(rows) < min_frames:
            raise CalibrationError(
                f"sensor {name!r} has {len(rows)} valid frames of {len(q)}, fewer than "
                f"min_frames={min_frames}; is it connected and reading?"
            )
        rot = Rotation.from_quat(
            rows / np.linalg.norm(rows, axis=1, keepdims=True), scalar_first=True
        )
        mean = rot.mean()
        spread = float(np.percentile(np.degrees((mean.inv() * rot).magnitude()), 95))
        if spread > max_spread_deg:
            raise CalibrationError(
                f"sensor {name!r} moved {spread:.1f} deg (95th percentile) during the "
                f"capture, more than max_spread_deg={max_spread_deg!r}. Hold the hand "
                "still (flat, fingers extended and together, wrist neutral) and "
                "capture again."
            )
        means.append(mean.as_quat(canonical=True, scalar_first=True))
        counts.append(len(rows))
        spreads.append(spread)
    return StaticPose(
        quaternions=np.array(means),
        sensor_names=names,
        n_frames=tuple(counts),
        spread_deg=tuple(spreads),
        created=_now(),
        meta=dict(meta or {}),
    )


# ================================================== capture from a device
def capture_frames(board: Any, n_frames: int, *, timeout: float = 5.0) -> list[Any]:
    """Read ``n_frames`` frames from an open device.

    Parameters
    ----------
    board : Device
        An open driver, e.g. :class:`handtool.devices.imu_board.IMUBoard`.
    n_frames : int
    timeout : float, default=5.0
        Longest wait in seconds for any one frame.

    Returns
    -------
    list of Frame

    Raises
    ------
    CalibrationError
        When no frame arrives within ``timeout`` (board not streaming).
    DeviceError
        When the device is lost (from the driver).
    """
    if not isinstance(n_frames, int) or n_frames < 1:
        raise ValueError(f"n_frames={n_frames!r} must be a positive integer.")
    frames = []
    while len(frames) < n_frames:
        frame = board.read(timeout=timeout)
        if frame is None:
            raise CalibrationError(
                f"no frame from {board!r} within {timeout} s after {len(frames)} of "
                f"{n_frames}; is the board streaming?"
            )
        frames.append(frame)
    return frames


def capture_hx711(
    board: Any, n_samples: int, *, timeout: float = 5.0
) -> NDArray[np.int64]:
    """Collect ``n_samples`` new HX711 samples from an open glove board.

    Held values (frames without a new HX711 sample) are skipped, so each
    sample counts once.

    Returns
    -------
    counts : ndarray of int64, shape (n_samples,)
    """
    if not isinstance(n_samples, int) or n_samples < 1:
        raise ValueError(f"n_samples={n_samples!r} must be a positive integer.")
    out: list[int] = []
    deadline = time.monotonic() + timeout
    while len(out) < n_samples:
        frame = board.read(timeout=max(0.0, deadline - time.monotonic()))
        if frame is not None and frame.hx711_new:
            out.append(int(frame.hx711_counts))
            deadline = time.monotonic() + timeout
        elif time.monotonic() >= deadline:
            raise CalibrationError(
                f"no new HX711 sample from {board!r} within {timeout} s after "
                f"{len(out)} of {n_samples}; is the strain gauge amplifier connected?"
            )
    return np.array(out, dtype=np.int64)


def calibrate_jaw(
    board: Any,
    angles: Sequence[float] = (0.0, 10.0, 20.0, 30.0),
    *,
    n_samples: int = 40,
    prompt: Callable[[str], object] = input,
    tare_angle: float | None = None,
    extrapolate: str = "clip",
    timeout: float = 5.0,
) -> JawCalibration:
    """Interactive jaw calibration: ask for each angle, record, fit.

    Parameters
    ----------
    board : IMUBoard
        An open glove board.
    angles : sequence of float, default=(0, 10, 20, 30)
        Jaw angles in degrees the operator sets in turn (with a gauge block).
    n_samples : int, default=40
        New HX711 samples recorded at each angle (half a second at 80 Hz).
    prompt : callable, default=input
        Called with a message before each angle; returns when the jaw is set.
    tare_angle, extrapolate
        See :func:`fit_jaw_calibration`.
    timeout : float, default=5.0
        Longest wait for one HX711 sample.

    Returns
    -------
    JawCalibration
    """
    counts, labels = [], []
    for a in angles:
        prompt(f"Set the jaw to {float(a):g} deg, hold it still, then press Enter.")
        c = capture_hx711(board, n_samples, timeout=timeout)
        counts.append(c)
        labels.append(np.full(c.shape, float(a)))
    info = board.info() if hasattr(board, "info") else None
    return fit_jaw_calibration(
        np.concatenate(counts),
        np.concatenate(labels),
        tare_angle=tare_angle,
        extrapolate=extrapolate,
        meta={
            "device": getattr(info, "url", ""),
            "firmware": getattr(info, "firmware", ""),
        },
    )


def capture_static_pose(
    board: Any,
    n_frames: int = 200,
    *,
    hand_model: HandModel | None = None,
    min_frames: int | None = None,
    max_spread_deg: float = 5.0,
    timeout: float = 5.0,
) -> StaticPose:
    """Record the static pose from an open glove board and average it.

    Parameters
    ----------
    board : IMUBoard
        An open glove board; hold the hand flat, fingers extended and
        together, wrist neutral, while it records.
    n_frames : int, default=200
        Frames to record (2 s at 100 Hz).
    hand_model : HandModel, optional
        Gives the sensor names; default :func:`handtool.hand.default_hand_model`.
    min_frames : int, optional
        Fewest valid frames per sensor; default half of ``n_frames``.
    max_spread_deg, timeout
        See :func:`fit_static_pose` and :func:`capture_frames`.

    Returns
    -------
    StaticPose
    """
    model = hand_model or default_hand_model()
    frames = capture_frames(board, n_frames, timeout=timeout)
    info = board.info() if hasattr(board, "info") else None
    return fit_static_pose(
        np.stack([f.quaternions for f in frames]),
        np.stack([f.valid for f in frames]),
        sensor_names=model.sensor_names,
        min_frames=max(1, n_frames // 2) if min_frames is None else min_frames,
        max_spread_deg=max_spread_deg,
        meta={
            "device": getattr(info, "url", ""),
            "firmware": getattr(info, "firmware", ""),
            "first_counter": int(frames[0].counter),
            "last_counter": int(frames[-1].counter),
        },
    )


# ==================================================================== files
def _check_kind(data: Any, kind: str) -> None:
    if not isinstance(data, dict) or data.get("kind") != kind:
        got = data.get("kind") if isinstance(data, dict) else type(data).__name__
        raise CalibrationError(f"not a {kind!r} file (kind={got!r}).")
    if data.get("version") != _FILE_VERSION:
        raise CalibrationError(
            f"{kind} file version {data.get('version')!r} is not supported (this "
            f"handtool reads version {_FILE_VERSION}); upgrade handtool."
        )


def _save(data: dict[str, Any], path: str | Path) -> Path:
    path = Path(path)
    path.write_text(json.dumps(data, indent=2) + "\n", encoding="utf-8")
    return path


def _load(build: Callable[[dict[str, Any]], Any], path: str | Path) -> Any:
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except json.JSONDecodeError as err:
        raise CalibrationError(f"cannot parse {str(path)!r} as JSON: {err}") from err
    try:
        return build(data)
    except CalibrationError as err:
        raise CalibrationError(f"{str(path)!r}: {err}") from err
