"""The jaw gauge: HX711 counts -> jaw angle, a monotone fit with a tare."""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.interpolate import PchipInterpolator

from ..devices.imu_board import HX711_MAX, HX711_MIN
from ..exceptions import CalibrationError
from ._files import _FILE_VERSION, _JAW_KIND, _check_kind, _load, _now, _save

__all__ = ["JawCalibration", "fit_jaw_calibration"]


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
    saturated = (c <= HX711_MIN) | (c >= HX711_MAX)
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
