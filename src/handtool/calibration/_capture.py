"""Calibrating from an open board: the functions the command line calls."""

from __future__ import annotations

import time
from collections import deque
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._checks import check_number
from ..exceptions import CalibrationError
from ..hand import HandModel, default_hand_model
from ._jaw import JawCalibration, fit_jaw_calibration
from ._pose import StaticPose, fit_static_pose

__all__ = [
    "calibrate_jaw",
    "capture_frames",
    "capture_held_counts",
    "capture_hx711",
    "capture_static_pose",
    "wait_for_still_frames",
]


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
    check_number("n_frames", n_frames, low=1, inclusive=True, integer=True)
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


def _discard_buffered(board: Any) -> int:
    """Drop the frames already waiting in the driver; returns how many."""
    n = 0
    while board.read_nowait() is not None:
        n += 1
    return n


def capture_hx711(
    board: Any, n_samples: int, *, timeout: float = 5.0, discard_buffered: bool = True
) -> NDArray[np.int64]:
    """Collect ``n_samples`` new HX711 samples from an open glove board.

    Held values (frames without a new HX711 sample) are skipped, so each
    sample counts once.

    Parameters
    ----------
    board : IMUBoard
        An open glove board.
    n_samples : int
    timeout : float, default=5.0
        Longest wait in seconds for one new sample.
    discard_buffered : bool, default=True
        First drop the frames already waiting in the driver: they were
        measured before this call (before the operator set the jaw).

    Returns
    -------
    counts : ndarray of int64, shape (n_samples,)
    """
    check_number("n_samples", n_samples, low=1, inclusive=True, integer=True)
    if discard_buffered:
        _discard_buffered(board)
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


def _held(counts: NDArray[np.float64], seconds: float) -> tuple[bool, float]:
    """Whether counts over ``seconds`` hold still; and their noise (counts, 1 sd).

    The noise is estimated robustly from successive differences (a slow
    drift or one step barely moves it); the counts hold when the line
    through them drifts less than six noise widths over the window and no
    sample strays further than eight from it.
    """
    d = np.diff(counts)
    noise = max(1.4826 * float(np.median(np.abs(d - np.median(d)))) / np.sqrt(2), 1.0)
    t = np.linspace(0.0, seconds, counts.size)
    slope, intercept = np.polyfit(t, counts, 1)
    residual = counts - (slope * t + intercept)
    return (
        abs(slope) * seconds <= 6 * noise and np.abs(residual).max() <= 8 * noise,
        noise,
    )


def capture_held_counts(
    board: Any,
    *,
    hold_s: float = 2.0,
    previous: float | None = None,
    timeout: float = 60.0,
) -> NDArray[np.int64]:
    """Wait until the jaw is held still, at a new angle, and return those counts.

    Hands-free calibration: the operator sets the jaw and holds it; this
    watches the HX711 counts until they have held still for ``hold_s``
    seconds (see the criterion below) at a level clearly apart from
    ``previous``, the last angle's.

    Parameters
    ----------
    board : IMUBoard
        An open glove board.
    hold_s : float, default=2.0
        Seconds the counts must hold still.
    previous : float, optional
        Median counts of the previous angle: a plateau closer to it than
        eight noise widths is the old angle still held, and is skipped.
    timeout : float, default=60.0
        Longest wait in seconds for a held angle.

    Returns
    -------
    counts : ndarray of int64
        The samples of the held window (``hold_s`` seconds of them).

    Raises
    ------
    CalibrationError
        When no held angle is seen within ``timeout``, or no HX711 sample
        arrives for 5 s.

    Notes
    -----
    The counts hold still when the line fitted through the window drifts
    by less than six noise widths over it and no sample lies more than
    eight from the line; the noise is estimated from successive
    differences, so it needs no prior knowledge of the gauge.
    """
    check_number("hold_s", hold_s)
    _discard_buffered(board)
    window: deque[tuple[int, int]] = deque()  # (host_ns, counts) of new samples
    start = last = time.monotonic()
    while True:
        now = time.monotonic()
        if now - start > timeout:
            seen = (
                ""
                if previous is None
                else f" apart from the last angle's {previous:.0f} counts"
            )
            raise CalibrationError(
                f"the jaw was not held still{seen} for {hold_s:g} s within {timeout:g} s. "
                "Set the jaw with the gauge block and keep it still; if the gauge is "
                "noisy, calibrate with key presses instead."
            )
        frame = board.read(timeout=1.0)
        if frame is None or not frame.hx711_new:
            if time.monotonic() - last > 5.0:
                raise CalibrationError(
                    f"no new HX711 sample from {board!r} within 5 s; is the strain "
                    "gauge amplifier connected?"
                )
            continue
        last = time.monotonic()
        window.append((int(frame.host_ns), int(frame.hx711_counts)))
        while window[-1][0] - window[0][0] > hold_s * 1e9:
            window.popleft()
        span = (window[-1][0] - window[0][0]) / 1e9
        if span < 0.95 * hold_s or len(window) < 8:
            continue
        values = np.array([c for _, c in window], dtype=np.float64)
        still, noise = _held(values, span)
        if still and (
            previous is None or abs(float(np.median(values)) - previous) > 8 * noise
        ):
            return values.astype(np.int64)


def calibrate_jaw(
    board: Any,
    angles: Sequence[float] = (0.0, 10.0, 20.0, 30.0),
    *,
    n_samples: int = 40,
    prompt: Callable[[str], object] = input,
    tare_angle: float | None = None,
    extrapolate: str = "clip",
    timeout: float = 5.0,
    hands_free: bool = False,
    hold_s: float = 2.0,
) -> JawCalibration:
    """Jaw calibration: ask for each angle, record, fit.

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
    tare_angle : float, optional
        The rest angle the tare is taken at; default the smallest angle (see
        :func:`fit_jaw_calibration`).
    extrapolate : {"clip", "linear"}, default="clip"
        Outside the calibrated counts: hold the end angles, or continue along
        the end slopes (see :class:`JawCalibration`).
    timeout : float, default=5.0
        Longest wait for one HX711 sample.
    hands_free : bool, default=False
        No key press: ``prompt`` only tells the operator which angle to set
        (its return is not waited for); the counts held still for
        ``hold_s`` seconds at a new level are that angle's
        (:func:`capture_held_counts`, which waits up to a minute per
        angle), and ``n_samples`` is not used.
    hold_s : float, default=2.0
        With ``hands_free``: how long the operator holds each angle.

    Returns
    -------
    JawCalibration
    """
    counts, labels = [], []
    previous = None
    for a in angles:
        if not hands_free:
            prompt(f"Set the jaw to {float(a):g} deg, hold it still, then press Enter.")
            c = capture_hx711(board, n_samples, timeout=timeout)
        else:
            prompt(f"Set the jaw to {float(a):g} deg and hold it still ({hold_s:g} s).")
            c = capture_held_counts(board, hold_s=hold_s, previous=previous)
            previous = float(np.median(c))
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
            **({"hands_free_hold_s": float(hold_s)} if hands_free else {}),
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
    discard_buffered: bool = True,
    hands_free: bool = False,
    still_deg: float = 2.0,
    hands_free_timeout: float = 60.0,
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
    max_spread_deg : float, default=5.0
        See :func:`fit_static_pose`.
    timeout : float, default=5.0
        Longest wait for one frame (see :func:`capture_frames`).
    discard_buffered : bool, default=True
        First drop the frames already waiting in the driver: they were
        measured before this call (before the operator held the pose).
    hands_free : bool, default=False
        Wait for the hand to hold still: the first ``n_frames`` frames in a
        row in which no sensor strays more than ``still_deg`` from its mean
        (:func:`wait_for_still_frames`), rather than the next ``n_frames``.
    still_deg : float, default=2.0
        With ``hands_free``: the stillness asked for (95th percentile of
        each sensor's angle from its mean over the window).
    hands_free_timeout : float, default=60.0
        With ``hands_free``: longest wait in seconds for the still pose.

    Returns
    -------
    StaticPose

    Examples
    --------
    With the emulated board, its glove held still:

    >>> from handtool.devices.imu_board import BoardEmulator, IMUBoard, demo_streams
    >>> imu, hx711 = demo_streams(amplitude_deg=0.0)
    >>> emu = BoardEmulator(imu=imu, hx711=hx711, rate_hz=500.0)
    >>> with emu.serve_pyserial() as address:
    ...     with IMUBoard(f"imu-board+pyserial://{address}") as board:
    ...         pose = capture_static_pose(board, 50)
    ...         counts = capture_hx711(board, 10)
    >>> pose.reference.shape, pose.n_frames[0], counts.shape
    ((48,), 50, (10,))
    """
    model = hand_model or default_hand_model()
    if discard_buffered:
        _discard_buffered(board)
    if hands_free:
        frames = wait_for_still_frames(
            board,
            n_frames,
            still_deg=still_deg,
            timeout=hands_free_timeout,
            frame_timeout=timeout,
        )
    else:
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


def _spread_deg(q: NDArray[np.float64], valid: NDArray[np.bool_]) -> float:
    """Largest 95th-percentile angle (deg) of a sensor from its mean, over frames."""
    worst = 0.0
    for i in range(q.shape[1]):
        rows = q[valid[:, i], i]
        if len(rows) < 2:
            return np.inf
        rows = rows * np.sign(rows @ rows[0])[:, None]  # one hemisphere
        mean = rows.mean(axis=0)
        mean /= np.linalg.norm(mean)
        cos = np.clip(np.abs(rows @ mean), 0.0, 1.0)
        worst = max(worst, float(np.percentile(np.degrees(2 * np.arccos(cos)), 95)))
    return worst


def wait_for_still_frames(
    board: Any,
    n_frames: int,
    *,
    still_deg: float = 2.0,
    timeout: float = 60.0,
    frame_timeout: float = 5.0,
) -> list[Any]:
    """Wait until the glove holds still for ``n_frames`` frames; return them.

    Hands-free static pose: the operator lays the hand flat and keeps it
    still; the first ``n_frames`` frames in a row in which every sensor
    stays within ``still_deg`` of its mean (95th percentile) are returned.

    Parameters
    ----------
    board : IMUBoard
        An open glove board.
    n_frames : int
        Frames the hand must hold still (200: 2 s at 100 Hz).
    still_deg : float, default=2.0
    timeout : float, default=60.0
        Longest wait in seconds for the still pose.
    frame_timeout : float, default=5.0
        Longest wait for any one frame.

    Returns
    -------
    list of Frame

    Raises
    ------
    CalibrationError
        When the hand does not hold still within ``timeout``.
    """
    check_number("n_frames", n_frames, low=2, inclusive=True, integer=True)
    window: deque[Any] = deque(maxlen=n_frames)
    start = time.monotonic()
    since_check = 0
    best = np.inf
    while time.monotonic() - start <= timeout:
        window.extend(capture_frames(board, 1, timeout=frame_timeout))
        since_check += 1
        if len(window) < n_frames or since_check < 5:
            continue
        since_check = 0
        q = np.stack([f.quaternions for f in window])
        valid = np.stack([f.valid for f in window]) & np.isfinite(q).all(axis=2)
        spread = _spread_deg(np.nan_to_num(q), valid)
        best = min(best, spread)
        if spread <= still_deg:
            return list(window)
    raise CalibrationError(
        f"the glove did not hold still (every sensor within {still_deg:g} deg) for "
        f"{n_frames} frames within {timeout:g} s; the stillest stretch moved "
        f"{best:.1f} deg. Lay the hand flat, fingers extended and together, and keep "
        "it still."
    )
