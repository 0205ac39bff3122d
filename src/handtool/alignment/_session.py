"""A whole session on one clock and one grid."""

from __future__ import annotations

import warnings
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..exceptions import AlignmentError, DataWarning
from ..hand import HandModel, default_hand_model
from ..timeseries import Stream
from ._clock import ClockModel, device_time, fit_clock
from ._lag import LagReport, _coarse, angular_velocity, lag_from_grid
from ._resample import make_grid, resample_linear, resample_orientation

__all__ = ["AlignedSession", "align_session", "session_streams"]

#: Low-pass of the angular velocities the lag is estimated from, Hz.
_LAG_LOWPASS_HZ = 2.0


@dataclass
class AlignedSession:
    """Every stream of a session on one host-clock grid.

    Arrays have one row per grid point; a masked value is NaN.

    Attributes
    ----------
    t_ns : ndarray of int64, shape (m,)
        Grid times on the host clock (``monotonic_ns``).
    rate : float
        Grid rate, Hz.
    imu_quaternion : ndarray of shape (m, n_sensors, 4)
        **(w, x, y, z)**, canonical sign.
    imu_mask : ndarray of bool, shape (m, n_sensors)
    tools : dict of str to dict
        Per Polaris tool: ``"quaternion"`` (m, 4) w-first, ``"translation"``
        (m, 3) mm, ``"mask"`` (m,).
    hx711_counts : ndarray of float64, shape (m,) or None
        Raw counts, interpolated; a sample stands for the middle of its
        conversion period (half a period before the board read it).
    hx711_mask : ndarray of bool, shape (m,) or None
    clocks : dict of str to ClockModel
    lag : LagReport or None
        The glove-to-tracker lag found, or ``None`` when not estimated.
    lag_applied_s : float
        The lag subtracted from the tracker's times.
    hand_model : HandModel
    name : str
        Session name (the group of its rows in a data set).
    meta : dict
    """

    t_ns: NDArray[np.int64]
    rate: float
    imu_quaternion: NDArray[np.float64]
    imu_mask: NDArray[np.bool_]
    tools: dict[str, dict[str, NDArray[Any]]]
    hx711_counts: NDArray[np.float64] | None
    hx711_mask: NDArray[np.bool_] | None
    clocks: dict[str, ClockModel]
    lag: LagReport | None
    lag_applied_s: float
    hand_model: HandModel
    name: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.t_ns)

    @property
    def t(self) -> NDArray[np.float64]:
        """Grid times in seconds since the first grid point."""
        return (self.t_ns - self.t_ns[0]) / 1e9 if len(self.t_ns) else np.empty(0)

    def report(self) -> str:
        """Clocks, lag and coverage in a few lines."""
        lines = [f"session {self.name!r}: {len(self)} grid points at {self.rate:g} Hz"]
        for key, m in self.clocks.items():
            shared = [k for k, v in self.clocks.items() if v is m and k != key]
            if shared and list(self.clocks).index(shared[0]) < list(self.clocks).index(
                key
            ):
                lines.append(
                    f"  clock {key!r}: on the {shared[0]!r} clock (same device)"
                )
            else:
                lines.append(f"  {m}")
        if self.lag is not None:
            lines.append(f"  lag: {self.lag}")
        lines.append(f"  lag applied: {self.lag_applied_s * 1e3:.2f} ms")
        cover = {"imu (all sensors)": self.imu_mask.all(axis=1)}
        cover.update({f"polaris {k}": v["mask"] for k, v in self.tools.items()})
        if self.hx711_mask is not None:
            cover["hx711"] = self.hx711_mask
        for k, m in cover.items():
            lines.append(f"  {k}: {m.mean() * 100:.1f} % of grid points valid")
        return "\n".join(lines)


def session_streams(session: Any) -> dict[str, Stream]:
    """The ``{"imu", "hx711", "polaris"}`` streams of a recording or simulation.

    Accepts a :class:`~handtool.recording.Recording`, a simulated session
    (anything with a ``streams`` mapping), or a mapping of streams.
    """
    streams = getattr(session, "streams", session)
    if not isinstance(streams, Mapping):
        raise TypeError(
            f"cannot find streams in a {type(session).__name__}; pass a Recording, "
            "a simulated session or a dict of handtool.timeseries.Stream."
        )
    out: dict[str, Stream] = {}
    for key, s in streams.items():
        if not isinstance(s, Stream):
            raise TypeError(f"streams[{key!r}] is a {type(s).__name__}, not a Stream.")
        name = s.name if s.name in ("imu", "hx711", "polaris") else key
        if name in out:
            raise AlignmentError(
                f"the session has several {name!r} streams ({sorted(streams)!r}); pass "
                "a dict with the one glove and the one tracker to align."
            )
        out[name] = s
    for need in ("imu", "polaris"):
        if need not in out:
            raise AlignmentError(
                f"the session has no {need!r} stream (it has {sorted(out)!r}); both the "
                "glove ('imu') and the tracker ('polaris') are needed."
            )
    return out


def _order(t: NDArray[np.int64]) -> slice | NDArray[np.intp]:
    """Indices that sort ``t``; a slice (no copy) when it is sorted already."""
    if len(t) < 2 or (np.diff(t) >= 0).all():
        return slice(None)
    return np.argsort(t, kind="stable")


def _counter_rate(x_ns: NDArray[np.float64], counter: NDArray[np.int64]) -> float:
    """Samples per second of a counter against a device time (robust)."""
    dc = np.diff(counter)
    dx = np.diff(x_ns)
    ok = (dc > 0) & (dx > 0)
    if not ok.any():
        raise AlignmentError("the HX711 counter never advances; cannot find its rate.")
    return float(1e9 / np.median(dx[ok] / dc[ok]))


def _period(t: NDArray[np.int64]) -> float:
    d = np.diff(t)
    d = d[d > 0]
    if not len(d):
        raise AlignmentError("a stream's times never advance; cannot find its period.")
    return float(np.median(d))


def _tools(polaris: Stream) -> list[str]:
    return [
        k[: -len("/quaternion")] for k in polaris.fields if k.endswith("/quaternion")
    ]


def align_session(
    session: Any,
    *,
    rate: float = 30.0,
    lag: float | str | None = "estimate",
    glove_sensor: str = "auto",
    wrist_tool: str = "wrist",
    hand_model: HandModel | None = None,
    max_gap: float = 1.5,
    lowpass_hz: float | str | None = "auto",
    clock_quantile: float | None = None,
    max_lag_s: float = 0.5,
    name: str | None = None,
) -> AlignedSession:
    """Put a session's streams on one clock and one grid.

    1. Fit each stream's clock (:func:`fit_clock`); the HX711's board time is
       mapped with the board's (IMU) clock model when the board sends it.
    2. Estimate the tracker's lag behind the glove from the angular
       velocities of ``glove_sensor`` and ``wrist_tool`` on the grid (see
       :func:`estimate_lag`) and subtract it from the tracker's times, if
       the estimate is confident. Too little shared motion for an estimate
       (the wrist marker hidden most of the time) is no error: no lag is
       applied and :attr:`AlignedSession.lag` is a report that is not
       confident, with ``lag_s`` NaN and the reason.
    3. Resample onto a grid at ``rate`` over the time both the glove and the
       tracker recorded: Slerp for orientations, linear for positions and
       counts, low-passed first where the stream is faster than the grid,
       never across a gap (masked instead).

    Parameters
    ----------
    session : Recording, simulated session or mapping of Stream
        Needs ``"imu"`` and ``"polaris"`` streams; ``"hx711"`` optional.
    rate : float, default=30.0
        Grid rate in Hz (the study's).
    lag : "estimate", float or None, default="estimate"
        ``"estimate"``: from the data. A number: that lag in seconds.
        ``None``: no lag correction.
    glove_sensor : str, default="auto"
        The glove sensor on the segment that carries ``wrist_tool``.
        ``"auto"`` tries the root (forearm) and the hand sensor and keeps
        the one whose motion matches the marker's best.
    wrist_tool : str, default="wrist"
    hand_model : HandModel, optional
        Sensor order of the IMU stream; the recording's, else the default.
    max_gap : float, default=1.5
        Gaps are neighbours further apart than this many nominal periods
        (for the tracker, which is polled, periods of the stream or of the
        grid, whichever is longer: frames a busy host skipped are no gap
        at the grid's resolution).
    lowpass_hz : "auto", float or None, default="auto"
        Anti-alias cutoff for streams faster than the grid; ``"auto"`` is
        0.4 x ``rate``.
    clock_quantile : float, optional
        See :func:`fit_clock` (``quantile``).
    max_lag_s : float, default=0.5
    name : str, optional
        Session name; from the recording's file name when it has one.

    Returns
    -------
    aligned : AlignedSession
    """
    streams = session_streams(session)
    if hand_model is None:
        hand_model = getattr(session, "hand_model", None) or default_hand_model()
    if name is None:
        path = getattr(session, "path", None)
        name = str(
            getattr(path, "stem", "") or getattr(session, "name", "") or "session"
        )
    imu, pol = streams["imu"], streams["polaris"]
    hx = streams.get("hx711")
    q = np.asarray(imu["quaternion"], dtype=np.float64)
    if q.ndim != 3 or q.shape[1:] != (hand_model.n_sensors, 4):
        raise AlignmentError(
            f"the imu stream's quaternions have shape {q.shape!r}; the hand model "
            f"{hand_model.name!r} needs (n, {hand_model.n_sensors}, 4)."
        )
    tools = _tools(pol)
    if wrist_tool not in tools:
        raise AlignmentError(
            f"wrist_tool={wrist_tool!r} is not a Polaris tool of this session; "
            f"tools: {tools!r}."
        )

    clocks = {"imu": fit_clock(imu, quantile=clock_quantile)}
    imu_t, imu_ok = clocks["imu"].times(imu)
    clocks["polaris"] = fit_clock(pol, quantile=clock_quantile)
    pol_t, pol_ok = clocks["polaris"].times(pol)
    hx_t = hx_ok = None
    hx_note = ""
    if hx is not None and len(hx) >= 2:
        board = clocks["imu"]
        has_time = (
            "device_time_us" in hx.fields
            and (np.asarray(hx["device_time_us"]) >= 0).all()
        )
        if has_time and board.source == "device_time_us":
            x, _, _ = device_time(hx, source="device_time_us")
            # the board stamps a sample when it reads it; the value is the
            # mean over the conversion period that just ended
            hx_rate = float(hx.meta.get("rate_hz") or 0.0) or _counter_rate(
                x, hx.counter
            )
            hx_t = board.to_host(x, hx.host_ns) - round(0.5e9 / hx_rate)
            hx_note = (
                f"hx711 on the board clock, centred on its {hx_rate:g} Hz conversions"
            )
            hx_ok = np.ones(len(hx), bool)
            hx_ok[1:] = np.diff(hx.counter) != 0
            clocks["hx711"] = board
        else:
            clocks["hx711"] = fit_clock(hx, quantile=clock_quantile)
            hx_t, hx_ok = clocks["hx711"].times(hx)

    order_imu = _order(imu_t)
    order_pol = _order(pol_t)
    imu_t, imu_ok, q = imu_t[order_imu], imu_ok[order_imu], q[order_imu]
    imu_valid = (
        np.asarray(imu["valid"], bool)[order_imu] if "valid" in imu.fields else None
    )
    pol_t, pol_ok = pol_t[order_pol], pol_ok[order_pol]
    imu_period, pol_period = _period(imu_t), _period(pol_t)

    start = max(imu_t[imu_ok][0], pol_t[pol_ok][0])
    stop = min(imu_t[imu_ok][-1], pol_t[pol_ok][-1])
    grid = make_grid(int(start), int(stop), rate)
    cutoff = 0.4 * rate if lowpass_hz == "auto" else lowpass_hz

    def lp(period: float) -> float | None:
        return cutoff if cutoff is not None and 1e9 / period > 1.2 * rate else None

    valid = imu_ok[:, None] if imu_valid is None else imu_valid & imu_ok[:, None]
    imu_q, imu_mask = resample_orientation(
        imu_t,
        q,
        grid,
        period_ns=imu_period,
        valid=valid,
        max_gap=max_gap,
        lowpass_hz=lp(imu_period),
    )

    def resample_tool(tool: str, times: NDArray[np.int64]) -> dict[str, NDArray[Any]]:
        tq = np.asarray(pol[f"{tool}/quaternion"], np.float64)[order_pol]
        tr = np.asarray(pol[f"{tool}/translation"], np.float64)[order_pol]
        ok = pol_ok & np.isfinite(tq).all(axis=1) & np.isfinite(tr).all(axis=1)
        kw = {
            "period_ns": pol_period,
            "valid": ok,
            # The tracker is polled: a busy host skips camera frames, which is
            # no gap at the grid's resolution. Judge gaps at the coarser period.
            "max_gap": max_gap * max(1.0, 1e9 / rate / pol_period),
            "lowpass_hz": lp(pol_period),
        }
        qq, mq = resample_orientation(times, tq, grid, **kw)
        pp, mp = resample_linear(times, tr, grid, **kw)
        mask = mq & mp
        qq[~mask] = np.nan
        pp[~mask] = np.nan
        return {"quaternion": qq, "translation": pp, "mask": mask}

    report = None
    applied = 0.0
    if lag == "estimate":
        wrist = resample_tool(wrist_tool, pol_t)
        w_omega = angular_velocity(
            wrist["quaternion"], wrist["mask"], rate, lowpass_hz=_LAG_LOWPASS_HZ
        )
        if glove_sensor == "auto":
            names = list(dict.fromkeys([hand_model.root, hand_model.axes_sensor]))
        else:
            names = [glove_sensor]
        best: tuple[float, str, NDArray[np.float64]] | None = None
        for sensor in names:
            g = hand_model.sensor_index(sensor)
            omega = angular_velocity(
                imu_q[:, g], imu_mask[:, g], rate, lowpass_hz=_LAG_LOWPASS_HZ
            )
            _, r = _coarse(
                np.linalg.norm(omega, axis=1),
                np.linalg.norm(w_omega, axis=1),
                int(np.ceil(max_lag_s * rate)),
            )
            peak = float(np.max(r)) if len(r) else -np.inf
            if best is None or peak > best[0]:
                best = (peak, sensor, omega)
        assert best is not None
        try:
            report = lag_from_grid(
                best[2],
                w_omega,
                rate,
                max_lag_s=max_lag_s,
                lowpass_hz=_LAG_LOWPASS_HZ,
            )
        except AlignmentError as err:  # too little shared motion: no estimate
            both = np.isfinite(best[2]).all(axis=1) & np.isfinite(w_omega).all(axis=1)
            report = LagReport(
                lag_s=float("nan"),
                stderr_s=float("inf"),
                correlation=float("nan"),
                n_samples=int(both.sum()),
                max_lag_s=max_lag_s,
                reasons=[f"no estimate: {err}"],
            )
        report.glove_sensor = best[1]
        applied = report.lag_s if report.confident else 0.0
        if not report.confident:
            warnings.warn(
                f"session {name or '(unnamed)'}: the glove-tracker lag estimate is not "
                f"confident ({'; '.join(report.reasons)}), so no lag is applied. Glove "
                "and tracker may not have recorded the same motion (two emulators each "
                "playing its own session do not), or too little of it; give the lag "
                "if you know it.",
                DataWarning,
                stacklevel=2,
            )
    elif lag is not None:
        applied = float(lag)
    pol_t = pol_t - round(applied * 1e9)

    tool_out = {tool: resample_tool(tool, pol_t) for tool in tools}
    hx_counts = hx_mask = None
    lowpass = {"imu": lp(imu_period), "polaris": lp(pol_period), "hx711": None}
    if hx_t is not None:
        order = _order(hx_t)
        ht, hok = hx_t[order], hx_ok[order]
        hp = _period(ht[hok])
        lowpass["hx711"] = lp(hp)
        hx_counts, hx_mask = resample_linear(
            ht,
            np.asarray(hx["counts"], np.float64)[order],
            grid,
            period_ns=hp,
            valid=hok,
            max_gap=max_gap,
            lowpass_hz=lp(hp),
            counter=hx.counter[order],
        )
    return AlignedSession(
        t_ns=grid,
        rate=float(rate),
        imu_quaternion=imu_q,
        imu_mask=imu_mask,
        tools=tool_out,
        hx711_counts=hx_counts,
        hx711_mask=hx_mask,
        clocks=clocks,
        lag=report,
        lag_applied_s=applied,
        hand_model=hand_model,
        name=name,
        meta={
            "periods_ns": {"imu": imu_period, "polaris": pol_period},
            "lowpass_hz": lowpass,
            "hx711": hx_note,
        },
    )
