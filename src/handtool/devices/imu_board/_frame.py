"""The glove board's frame: 12 IMU quaternions and the HX711 sample."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._base import Frame

__all__ = ["NO_DEVICE_TIME", "BoardFrame"]

#: ``device_time_us`` of a dialect without a board clock (legacy).
NO_DEVICE_TIME = -1


@dataclass(frozen=True, slots=True)
class BoardFrame(Frame):
    """One frame of the glove board.

    Parameters
    ----------
    host_ns : int
        Host ``time.monotonic_ns()`` when the line's last byte was read.
    counter : int
        In v1, the board's sequence number, unwrapped past 2**32 and kept
        increasing across board restarts (a restart shifts it by a constant,
        see :attr:`BoardParser.restarts`). Legacy (no sequence number on the
        wire): a host-side count of frames decoded since the driver was
        created, so gaps in it never mean loss; lost legacy lines show up
        only as corrupt lines.
    quaternions : ndarray of float64, shape (n_sensors, 4)
        Unit quaternions, **(w, x, y, z) scalar first**, sensor to world,
        normalised from the raw values. A sensor that is not ``valid`` is
        NaN, never identity.
    valid : ndarray of bool, shape (n_sensors,)
        False for a sensor the board could not read (legacy
        ``[0,0,0,10000]``, v1 all zeros) or whose raw norm is off by more
        than the parser's ``norm_tolerance``.
    calibration : ndarray of uint8, shape (n_sensors, 4)
        BNO055 calibration levels 0-3 in the order sys, gyro, accel, mag.
        Legacy: the latest ``{"C<i>": ...}`` line seen for the sensor, zeros
        (not calibrated) until one arrives.
    device_time_us : int
        Board clock in microseconds since boot at the IMU read;
        :data:`NO_DEVICE_TIME` (-1) for legacy.
    hx711_counts : int
        The latest HX711 sample in raw counts (24-bit two's complement). It
        may be a held value: see ``hx711_new``.
    hx711_counter : int
        In v1, the board's HX711 sample counter (unwrapped). Legacy: a
        host-side count of distinct values. -1 before any sample.
    hx711_new : bool
        True when ``hx711_counts`` is a sample not delivered before. Legacy
        has no counter: a value that differs from the previous one is new, a
        repeated value is taken as held (rarely wrong, with tens of counts of
        noise; always wrong for a saturated ADC).
    hx711_time_us : int
        Board time of the HX711 sample; -1 for legacy.
    dialect : {"v1", "legacy"}
        The wire dialect the frame came in.

    Examples
    --------
    >>> import numpy as np
    >>> q = np.tile([1.0, 0.0, 0.0, 0.0], (12, 1))
    >>> f = BoardFrame(host_ns=0, counter=5, quaternions=q,
    ...                valid=np.ones(12, bool), calibration=np.zeros((12, 4), np.uint8),
    ...                device_time_us=50_000, hx711_counts=-1200, hx711_counter=4,
    ...                hx711_new=True, hx711_time_us=49_000, dialect="v1")
    >>> sorted(f.stream_records())
    ['hx711', 'imu']
    >>> f.stream_records()["hx711"]
    (4, {'counts': -1200, 'device_time_us': 49000})
    """

    quaternions: NDArray[np.float64]
    valid: NDArray[np.bool_]
    calibration: NDArray[np.uint8]
    device_time_us: int
    hx711_counts: int
    hx711_counter: int
    hx711_new: bool
    hx711_time_us: int
    dialect: str

    def stream_records(self) -> dict[str, tuple[int, dict[str, Any]]]:
        """The frame's samples for recording, per stream.

        Returns
        -------
        records : dict
            ``{"imu": (counter, {"quaternion", "calibration", "valid",
            "device_time_us"})}``, plus ``"hx711": (hx711_counter,
            {"counts", "device_time_us"})`` only when ``hx711_new``. The
            HX711 ``device_time_us`` is the HX711 sample's own board time.
        """
        records: dict[str, tuple[int, dict[str, Any]]] = {
            "imu": (
                self.counter,
                {
                    "quaternion": self.quaternions,
                    "calibration": self.calibration,
                    "valid": self.valid,
                    "device_time_us": self.device_time_us,
                },
            )
        }
        if self.hx711_new:
            records["hx711"] = (
                self.hx711_counter,
                {"counts": self.hx711_counts, "device_time_us": self.hx711_time_us},
            )
        return records

    def __repr__(self) -> str:
        return (
            f"BoardFrame(counter={self.counter}, dialect={self.dialect!r}, "
            f"valid={int(self.valid.sum())}/{self.valid.size}, "
            f"device_time_us={self.device_time_us}, hx711_counts={self.hx711_counts}"
            f"{' new' if self.hx711_new else ''})"
        )
