"""Calibrating from an open board: the functions the command line calls."""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from ..exceptions import CalibrationError
from ..hand import HandModel, default_hand_model
from ._jaw import JawCalibration, fit_jaw_calibration
from ._pose import StaticPose, fit_static_pose

__all__ = ["calibrate_jaw", "capture_frames", "capture_hx711", "capture_static_pose"]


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
    if not isinstance(n_samples, int) or n_samples < 1:
        raise ValueError(f"n_samples={n_samples!r} must be a positive integer.")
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
    discard_buffered: bool = True,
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
    discard_buffered : bool, default=True
        First drop the frames already waiting in the driver: they were
        measured before this call (before the operator held the pose).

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
