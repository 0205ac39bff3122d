"""The simulated surgeon: hand size, motor synergies, tempo, tremor, grip."""

from __future__ import annotations

from dataclasses import dataclass, field, fields, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._checks import check_number, check_numbers

__all__ = ["SYNERGY_NAMES", "TASKS", "Surgeon"]

#: Tasks of the study the simulator can perform, in the order of the study.
TASKS: tuple[str, ...] = ("cutting", "suturing", "knotting")

#: Latent motor synergies driving the fingers (columns of ``Surgeon.synergies``).
SYNERGY_NAMES: tuple[str, ...] = ("pinch", "roll", "tilt", "spread", "oppose")

# Joint order of the default hand model:
#   0 ff_j1 DIP, 1 ff_j2 PIP, 2 ff_j3 MCP, 3 ff_j4 abd,
#   4 mf_j1, 5 mf_j2, 6 mf_j3, 7 mf_j4,
#   8 th_j1 IP, 9 th_j2 MCP flex, 10 th_j3 MCP abd, 11 th_j4 CMC flex, 12 th_j5 CMC abd,
#   13 wr_j1 flexion, 14 wr_j2 deviation.
_REST = np.array(
    [
        15.0,
        55.0,
        37.0,
        -3.0,
        15.0,
        50.0,
        41.0,
        -6.0,
        9.0,
        8.0,
        2.0,
        26.0,
        5.0,
        -15.0,
        4.0,
    ]
)
# Degrees per unit of each synergy (columns in SYNERGY_NAMES order). Chosen
# so that, in the default grip, one unit of pinch opens the thumb-index
# aperture by about 4 mm, one unit of roll turns the thumb-index line by
# about 15 degrees about the shaft, tilt pitches the shaft by about 6 degrees
# and spread yaws it by about 5 degrees; the middle finger follows the index.
_SYNERGIES = np.array(
    [
        # pinch roll  tilt spread oppose
        [0.0, 0.1, 0.2, -0.3, -0.2],  # ff_j1
        [-0.3, 0.8, 2.8, -0.9, -1.9],  # ff_j2
        [-1.0, 1.6, 7.9, -1.0, -5.3],  # ff_j3
        [-1.5, -1.7, 2.7, 5.2, -1.2],  # ff_j4
        [0.0, 0.1, 0.2, -0.2, -0.2],  # mf_j1
        [-0.2, 0.5, 2.8, -0.6, -1.8],  # mf_j2
        [-0.7, 1.0, 7.6, -0.9, -4.7],  # mf_j3
        [-0.2, -0.2, 0.5, 1.0, -0.2],  # mf_j4
        [0.2, -0.4, 1.5, -0.2, -0.5],  # th_j1
        [0.3, -0.7, 2.9, -0.2, -0.9],  # th_j2
        [0.1, 0.1, 0.1, 0.3, -0.1],  # th_j3
        [0.6, -1.2, 5.1, -0.3, -1.6],  # th_j4
        [1.0, 1.3, 1.2, 2.7, -0.8],  # th_j5
        [0.0, 0.0, 0.0, 0.0, 0.0],  # wr_j1
        [0.0, 0.0, 0.0, 0.0, 0.0],  # wr_j2
    ]
)


def _default_rest() -> NDArray[np.float64]:
    return _REST.copy()


def _default_synergies() -> NDArray[np.float64]:
    return _SYNERGIES.copy()


def _default_proportions() -> NDArray[np.float64]:
    return np.ones(9)


@dataclass(frozen=True, eq=False)
class Surgeon:
    """The parameters that make one simulated surgeon move unlike another.

    A held-out surgeon is a real test of generalisation: hand size and
    proportions change the grip geometry (and so the map from joints to the
    tool), the synergy mix and rest posture change which joint combinations
    occur, and tempo and tremor change the motion's spectrum.

    Parameters
    ----------
    name : str, default="surgeon"
    hand_length_mm : float, default=185.0
        Wrist crease to middle fingertip; segment lengths scale with it.
    proportions : ndarray of shape (9,), default=ones
        Multipliers of the index (proximal, middle, distal), middle finger
        (same) and thumb (metacarpal, proximal, distal) segment lengths.
    rest_posture_deg : ndarray of shape (15,)
        Joint angles of the relaxed three-finger grip, in the default hand
        model's joint order. A simulation first closes it on the
        instrument: it moves the posture along this surgeon's pinch and roll
        synergies until the pads sit on the handles (typically 3 degrees on
        the joint moved most, rarely 10), so every surgeon holds the same
        instrument the same way.
    synergies : ndarray of shape (15, 5)
        Degrees per unit of each latent synergy, columns
        :data:`SYNERGY_NAMES` (pinch opens the thumb-index aperture and so
        the jaw, roll twiddles the tool between thumb and index, tilt flexes
        the fingers together, spread abducts, oppose moves the thumb).
    synergy_scale : ndarray of shape (5,), default=ones
        How much of each synergy this surgeon's free motion uses.
    speed : float, default=1.0
        Tempo: multiplies every rhythm frequency and motion bandwidth.
    motion_deg : float, default=1.0
        Amplitude multiplier of the random (non-rhythmic) motion.
    independent_deg : float, default=1.0
        RMS of each joint's own small motion, outside the synergies.
    tremor_deg : float, default=0.25
        RMS physiological tremor per joint, degrees.
    tremor_hz : float, default=10.0
        Centre of the tremor band (physiological: 8-12 Hz).
    roll_gain : float, default=0.6
        Tool roll per degree of thumb-index line rotation about the shaft
        (the handles turn with the pads through a compliant grip).
    grip_lag_s : float, default=0.04
        Grip compliance: the tool follows the fingers this much later.
    slip_deg : float, default=3.0
        RMS of the slow roll slip of the tool in the grip; it is invisible
        to the glove and sets an error floor on roll.
    slip_tau_s : float, default=8.0
        Time scale of the slip.

    Examples
    --------
    >>> s = Surgeon.random(random_state=0, name="A")
    >>> s.name, 8.0 <= s.tremor_hz <= 12.0
    ('A', True)
    >>> Surgeon().rest_posture_deg.shape
    (15,)
    """

    name: str = "surgeon"
    hand_length_mm: float = 185.0
    proportions: NDArray[np.float64] = field(
        default_factory=_default_proportions, repr=False
    )
    rest_posture_deg: NDArray[np.float64] = field(
        default_factory=_default_rest, repr=False
    )
    synergies: NDArray[np.float64] = field(
        default_factory=_default_synergies, repr=False
    )
    synergy_scale: NDArray[np.float64] = field(
        default_factory=lambda: np.ones(5), repr=False
    )
    speed: float = 1.0
    motion_deg: float = 1.0
    independent_deg: float = 1.0
    tremor_deg: float = 0.25
    tremor_hz: float = 10.0
    roll_gain: float = 0.6
    grip_lag_s: float = 0.04
    slip_deg: float = 3.0
    slip_tau_s: float = 8.0

    def __post_init__(self) -> None:
        shapes = {
            "proportions": (9,),
            "rest_posture_deg": (15,),
            "synergies": (15, len(SYNERGY_NAMES)),
            "synergy_scale": (len(SYNERGY_NAMES),),
        }
        for name, shape in shapes.items():
            arr = np.array(getattr(self, name), dtype=np.float64)
            if arr.shape != shape:
                raise ValueError(
                    f"Surgeon {name} must have shape {shape!r}, got {arr.shape!r}."
                )
            if not np.isfinite(arr).all():
                raise ValueError(
                    f"Surgeon {name} must be finite, got {arr.tolist()!r}."
                )
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        positive = ("hand_length_mm", "speed", "tremor_hz", "slip_tau_s")
        for name in positive:
            check_number(f"Surgeon {name}", getattr(self, name))
        for name in (
            "motion_deg",
            "independent_deg",
            "tremor_deg",
            "slip_deg",
            "grip_lag_s",
        ):
            check_number(f"Surgeon {name}", getattr(self, name), inclusive=True)
        check_numbers("Surgeon proportions", self.proportions.tolist())

    @classmethod
    def random(cls, random_state: Any = None, *, name: str = "surgeon") -> Surgeon:
        """Draw a plausible surgeon.

        Parameters
        ----------
        random_state : int, numpy Generator or None, default=None
        name : str, default="surgeon"

        Returns
        -------
        surgeon : Surgeon
        """
        from ._random import as_generator

        rng = as_generator(random_state)
        synergies = _SYNERGIES * (1.0 + 0.25 * rng.standard_normal(_SYNERGIES.shape))
        synergies += 0.3 * rng.standard_normal(_SYNERGIES.shape) * (_SYNERGIES != 0)
        return cls(
            name=name,
            hand_length_mm=float(rng.uniform(165.0, 205.0)),
            proportions=1.0 + 0.06 * rng.standard_normal(9),
            rest_posture_deg=_REST
            + rng.normal(0.0, 3.0, 15) * np.r_[np.ones(13), 2.0, 1.5],
            synergies=synergies,
            synergy_scale=np.exp(0.3 * rng.standard_normal(len(SYNERGY_NAMES))),
            speed=float(np.exp(rng.normal(0.0, 0.18))),
            motion_deg=float(np.exp(rng.normal(0.0, 0.2))),
            independent_deg=float(rng.uniform(0.6, 1.4)),
            tremor_deg=float(rng.uniform(0.1, 0.45)),
            tremor_hz=float(rng.uniform(8.0, 12.0)),
            roll_gain=float(rng.uniform(0.45, 0.75)),
            grip_lag_s=float(rng.uniform(0.025, 0.06)),
            slip_deg=float(rng.uniform(2.0, 4.0)),
            slip_tau_s=float(rng.uniform(5.0, 12.0)),
        )

    def replace(self, **changes: Any) -> Surgeon:
        """A copy with some parameters changed.

        Examples
        --------
        >>> Surgeon().replace(speed=1.5).speed
        1.5
        """
        known = {f.name for f in fields(self)}
        unknown = sorted(set(changes) - known)
        if unknown:
            raise TypeError(
                f"unknown Surgeon parameters {unknown!r}; known: {sorted(known)!r}."
            )
        return replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        """Plain-data form (lists for arrays), e.g. for session metadata.

        Examples
        --------
        >>> Surgeon.from_dict(Surgeon().to_dict()).speed
        1.0
        """
        out: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            out[f.name] = value.tolist() if isinstance(value, np.ndarray) else value
        return out

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> Surgeon:
        """Inverse of :meth:`to_dict`."""
        return cls(
            **{
                k: (np.asarray(v) if isinstance(v, list) else v)
                for k, v in data.items()
            }
        )
