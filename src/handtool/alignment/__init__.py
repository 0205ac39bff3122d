"""Alignment: one clock, one grid, gaps kept as gaps.

The streams of a session arrive on three clocks (the glove board's, the
Polaris camera's, the host's) and at three rates (100 Hz IMUs, 10 or 80 Hz
HX711, 60 Hz Polaris), with transport jitter, occasional device restarts and
occlusion gaps. This module puts them on the host clock with the devices'
precision (:func:`fit_clock`), finds the residual lag between glove and
tracker from the data (:func:`estimate_lag`), resamples everything onto one
grid without ever interpolating across a gap (:func:`resample_orientation`,
:func:`resample_linear`, :func:`align_session`), and builds the training
arrays (:func:`build_dataset`).
"""

from ._clock import DEFAULT_RATES, ClockModel, ClockSegment, device_time, fit_clock
from ._dataset import build_dataset, to_dataset
from ._lag import LagReport, angular_velocity, estimate_lag
from ._resample import gaussian_sigma, make_grid, resample_linear, resample_orientation
from ._session import AlignedSession, align_session, session_streams

__all__ = [
    "DEFAULT_RATES",
    "AlignedSession",
    "ClockModel",
    "ClockSegment",
    "LagReport",
    "align_session",
    "angular_velocity",
    "build_dataset",
    "device_time",
    "estimate_lag",
    "fit_clock",
    "gaussian_sigma",
    "make_grid",
    "resample_linear",
    "resample_orientation",
    "session_streams",
    "to_dataset",
]
