"""Ground-truth parameters of the simulated hardware: clocks and the jaw gauge."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ["HX711_MAX", "HX711_MIN", "DeviceClock", "JawGauge"]

#: Saturation limits of the HX711's 24-bit two's-complement output.
HX711_MIN = -(1 << 23)
HX711_MAX = (1 << 23) - 1


@dataclass(frozen=True)
class DeviceClock:
    """How one device's clock relates to the common (true) time base.

    The common time base is the host's monotonic clock, shifted so that the
    session starts at ``t = 0`` (``host_ns = host_t0_ns + t * 1e9``). A
    device's clock reads ``device_s = offset_s + t * (1 + drift_ppm * 1e-6)``
    seconds, and it takes samples on its own clock's schedule
    (``device_s = k / rate_hz`` for its counter ``k``). The host receives a
    sample taken at true time ``t`` at ``t + latency_s + e``, where ``e`` is a
    zero-mean, right-skewed transport jitter with standard deviation
    ``jitter_s`` (receipt times of one stream never go backwards).

    Parameters
    ----------
    name : str
        ``"board"`` (glove MCU: IMU frames and HX711 read times),
        ``"hx711"`` (the ADC's own oscillator) or ``"polaris"`` (the
        camera's frame clock).
    rate_hz : float
        Nominal sample rate on the device's own clock.
    offset_s : float
        Device clock reading at ``t = 0`` (e.g. time since power-up).
    drift_ppm : float
        Rate error of the device clock against the host's, parts per
        million (positive: the device clock runs fast).
    latency_s : float
        Mean delay from taking a sample to the host receiving it.
    jitter_s : float
        Standard deviation of that delay.

    Examples
    --------
    >>> clock = DeviceClock("board", 100.0, offset_s=12.0, drift_ppm=50.0)
    >>> round(float(clock.device_time(1000.0)) - 12.0 - 1000.0, 9)
    0.05
    >>> round(float(clock.true_time(clock.device_time(3.25))), 12)
    3.25
    """

    name: str
    rate_hz: float
    offset_s: float = 0.0
    drift_ppm: float = 0.0
    latency_s: float = 0.0
    jitter_s: float = 0.0

    @property
    def scale(self) -> float:
        """Device seconds per true second, ``1 + drift_ppm * 1e-6``."""
        return 1.0 + self.drift_ppm * 1e-6

    def device_time(self, t: ArrayLike) -> NDArray[np.float64]:
        """Device clock reading (s) at true times ``t`` (s)."""
        return self.offset_s + np.asarray(t, dtype=np.float64) * self.scale

    def true_time(self, device_s: ArrayLike) -> NDArray[np.float64]:
        """True time (s) at which the device clock reads ``device_s``."""
        return (np.asarray(device_s, dtype=np.float64) - self.offset_s) / self.scale


@dataclass(frozen=True)
class JawGauge:
    """Strain-gauge bridge on the needle holder, read by an HX711.

    ``counts = offset + gain * jaw * (1 + nonlinearity * jaw / 30)``, plus
    white noise of ``noise_counts`` RMS, rounded and saturated to 24 bits.
    ``offset`` is what a tare measures (jaw closed, 0 degrees).

    Parameters
    ----------
    offset : float
        Counts at jaw = 0.
    gain : float
        Counts per degree near jaw = 0 (either sign, by the bridge wiring).
    nonlinearity : float
        Relative change of the slope at 30 degrees (``0.05``: 5 % steeper).
    noise_counts : float
        RMS noise, counts (tens of counts at gain 128).

    Examples
    --------
    >>> gauge = JawGauge(offset=-12000.0, gain=2500.0, nonlinearity=0.04)
    >>> gauge.counts([0.0, 30.0]).tolist()
    [-12000.0, 66000.0]
    >>> float(np.round(gauge.jaw(gauge.counts(17.5)), 9))
    17.5
    """

    offset: float
    gain: float
    nonlinearity: float = 0.0
    noise_counts: float = 0.0

    def counts(self, jaw_deg: ArrayLike) -> NDArray[np.float64]:
        """Noise-free counts (float, not yet rounded) for jaw angles (deg)."""
        j = np.asarray(jaw_deg, dtype=np.float64)
        return self.offset + self.gain * j * (1.0 + self.nonlinearity * j / 30.0)

    def jaw(self, counts: ArrayLike) -> NDArray[np.float64]:
        """Inverse of :meth:`counts` on the branch through jaw = 0 (deg)."""
        c = (np.asarray(counts, dtype=np.float64) - self.offset) / self.gain
        a = self.nonlinearity / 30.0
        if a == 0.0:
            return c
        # Solve a*j^2 + j - c = 0 for the root that is ~c for small a.
        disc = np.maximum(1.0 + 4.0 * a * c, 0.0)
        return 2.0 * c / (1.0 + np.sqrt(disc))
