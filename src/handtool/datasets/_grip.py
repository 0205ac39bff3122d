"""Grip geometry: where the tool sits in the hand, from the finger joints.

The needle holder is held in the three-finger (pencil) grip: the index and
thumb pads pinch its handles, the middle finger's distal phalanx supports it
from below, and its back end rests in the first web space. Everything here
is in the hand frame (origin at the wrist joint centre, x distal along the
metacarpals, y radial towards the thumb, z dorsal) and in millimetres.

- The tool shaft runs from the web-space rest point through the centroid of
  the three finger contacts.
- The tool's roll follows the rotation of the thumb-index line about the
  shaft, scaled by ``Surgeon.roll_gain`` (the handles turn with the pads
  through a compliant grip) and saturating smoothly beyond about 45 degrees
  of line rotation.
- The jaw angle follows the thumb-index aperture (the handle spread),
  mapped onto 0-30 degrees with flat stops at both ends.

Both maps are the instrument's, the same for every surgeon: the jaw stops
are handle spreads in millimetres and the roll is zero at one angle of the
pad line about the shaft. A surgeon's hand adapts to the instrument, not
the other way round: :func:`closed_grip` moves a surgeon's relaxed posture
along their own pinch and roll synergies until the pads sit on the handles
as the instrument needs (:data:`GRIP_REST_MM` apart, the line at
:data:`ROLL_ZERO_DEG`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .._quaternion import (
    Components,
    qaxis,
    qconj,
    qfrom_frame,
    qmul,
    qrotate,
    rotate_components,
)
from ..hand import HandModel, default_hand_model
from ._signals import smoothstep
from ._surgeon import Surgeon

REQUIRED_SENSORS = (
    "forearm",
    "hand",
    "th_metacarpal",
    "th_proximal",
    "th_distal",
    "ff_proximal",
    "ff_middle",
    "ff_distal",
    "mf_proximal",
    "mf_middle",
    "mf_distal",
)
JAW_MAX_DEG = 30.0
#: Pad distance (mm) at which the handles close the jaw (0 deg) ...
HANDLE_CLOSED_MM = 22.5
#: ... and at which the jaw is fully open (30 deg).
HANDLE_OPEN_MM = 34.0
#: Pad distance (mm) of the relaxed grip, the handles' spring barely loaded.
GRIP_REST_MM = 22.7
#: Angle of the thumb-index line about the shaft at zero tool roll (deg).
ROLL_ZERO_DEG = 51.0

# Nominal geometry of a 185 mm hand (hand frame, mm).
_FF_MCP = np.array([95.0, 20.0, 0.0])
_MF_MCP = np.array([93.0, 0.0, 0.0])
_TH_CMC = np.array([35.0, 25.0, -20.0])
_LENGTHS = np.array([44.0, 25.0, 20.0, 48.0, 29.0, 21.0, 44.0, 31.0, 25.0])
_PAD_MM = 6.0
_WEB = np.array([70.0, 32.0, 8.0])
_CONTACT_WEIGHTS = (0.4, 0.4, 0.2)  # index, thumb, middle
_ROLL_LIMIT = np.radians(45.0)


@dataclass(frozen=True)
class Grip:
    """A surgeon's grip: hand geometry and how the handles turn with the pads."""

    ff_mcp: NDArray[np.float64]
    mf_mcp: NDArray[np.float64]
    th_cmc: NDArray[np.float64]
    lengths: NDArray[np.float64]
    pad_mm: float
    web: NDArray[np.float64]
    roll_gain: float

    @classmethod
    def of(cls, surgeon: Surgeon) -> Grip:
        s = surgeon.hand_length_mm / 185.0
        return cls(
            ff_mcp=_FF_MCP * s,
            mf_mcp=_MF_MCP * s,
            th_cmc=_TH_CMC * s,
            lengths=_LENGTHS * s * surgeon.proportions,
            pad_mm=_PAD_MM * s,
            web=_WEB * s,
            roll_gain=float(surgeon.roll_gain),
        )


def _index(model: HandModel) -> dict[str, int]:
    return {name: model.sensor_index(name) for name in REQUIRED_SENSORS}


def check_model(model: HandModel) -> None:
    """The simulator needs the default glove's segments and joint names.

    The joints' Euler sequences, components and ranges may differ (the
    surgeon's postures and synergies are given per joint name).
    """
    missing = [n for n in REQUIRED_SENSORS if n not in model.sensor_names]
    if missing:
        raise ValueError(
            f"hand_model {model.name!r} lacks the sensors {missing!r} the grip "
            "simulation needs; give a model with the default glove's sensor "
            "names (its joint definitions may differ)."
        )
    expected = default_hand_model().joint_names
    if model.joint_names != expected:
        raise ValueError(
            f"hand_model {model.name!r} has the joints {list(model.joint_names)!r}; the "
            f"simulator drives the default glove's joints {list(expected)!r}, in that "
            "order (their sequences, components and ranges may differ)."
        )


def contacts(
    model: HandModel,
    grip: Grip,
    seg: list[Components | None],
    *,
    middle: bool = True,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64] | None]:
    """Index pad, thumb pad and middle-finger support points (n, 3), hand frame.

    ``seg`` are the segment orientations relative to the hand, as per-sensor
    component arrays (:func:`handtool.datasets._kinematics.segment_components`).
    With ``middle=False`` the middle finger's point is not computed (None).
    """
    ix = _index(model)
    L = grip.lengths
    pad = grip.pad_mm

    def chain(
        base: NDArray,
        names: tuple[str, str, str],
        lens: NDArray,
        tip: tuple[float, float, float],
    ) -> NDArray:
        px, py, pz = (float(v) for v in base)
        for name, vec in zip(
            names, ((lens[0], 0.0, 0.0), (lens[1], 0.0, 0.0), tip), strict=True
        ):
            rx, ry, rz = rotate_components(seg[ix[name]], vec)  # type: ignore[arg-type]
            px, py, pz = px + rx, py + ry, pz + rz
        return np.stack([px, py, pz], axis=-1)

    ff = chain(
        grip.ff_mcp,
        ("ff_proximal", "ff_middle", "ff_distal"),
        L[0:3],
        (0.7 * L[2], 0.0, -pad),
    )
    th = chain(
        grip.th_cmc,
        ("th_metacarpal", "th_proximal", "th_distal"),
        L[6:9],
        (0.7 * L[8], 0.0, -pad),
    )
    if not middle:
        return ff, th, None
    # The shaft lies on the radial side of the middle finger's distal phalanx.
    mf = chain(
        grip.mf_mcp,
        ("mf_proximal", "mf_middle", "mf_distal"),
        L[3:6],
        (0.5 * L[5], pad, -0.5 * pad),
    )
    return ff, th, mf


def grip_state(
    model: HandModel, grip: Grip, seg: NDArray[np.float64]
) -> tuple[
    NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]
]:
    """Tool frame in the hand frame, from finger segment orientations.

    Returns
    -------
    q_tool : (n, 4) tool-to-hand rotation, before slip
    origin : (n, 3) the contacts' centroid, mm, hand frame
    phi : (n,) angle (rad) of the thumb-index line about the shaft
    aperture : (n,) thumb-index pad distance, mm
    """
    ff, th, mf = contacts(model, grip, seg)
    w_ff, w_th, w_mf = _CONTACT_WEIGHTS
    origin = w_ff * ff + w_th * th + w_mf * mf
    shaft = origin - grip.web
    # The shaft never points radially in this grip, so the hand's radial
    # axis is a safe reference for the tool's y axis (z = x cross y).
    q0 = qfrom_frame(shaft, np.cross(shaft, [0.0, 1.0, 0.0]))
    line = ff - th
    # Components of the thumb->index line on the shaft frame's y and z axes.
    local = qrotate(qconj(q0), line)
    phi = np.arctan2(-local[:, 1], local[:, 2])
    aperture = np.linalg.norm(line, axis=1)
    return q0, origin, phi, aperture


def closed_grip(
    model: HandModel,
    grip: Grip,
    rest_deg: NDArray[np.float64],
    directions: NDArray[np.float64],
    segments: Callable[[NDArray[np.float64]], list[Components | None]],
) -> NDArray[np.float64]:
    """A relaxed posture moved onto the instrument's handles.

    Solves for the amounts ``x`` of the two ``directions`` (15, 2), joint
    degrees per unit (the surgeon's pinch and roll synergies), such that at
    ``rest_deg + directions @ x`` the pads are :data:`GRIP_REST_MM` apart and
    their line sits at :data:`ROLL_ZERO_DEG` about the shaft (Newton's
    method; ``segments`` maps joint angles (k, 15) to segment orientations in
    the hand frame). The steps are bounded, so an unreachable grip gives the
    nearest posture found, never a wild one.
    """
    target = np.array([GRIP_REST_MM, np.radians(ROLL_ZERO_DEG)])
    scale = np.array([1.0, np.radians(10.0)])  # 1 mm ~ 10 deg of line rotation
    x = np.zeros(2)
    step = 1e-3
    for _ in range(12):
        trial = x + np.array([[0.0, 0.0], [step, 0.0], [0.0, step]])
        _, _, phi, ap = grip_state(
            model, grip, segments(rest_deg + trial @ directions.T)
        )
        f = np.column_stack([ap, phi])
        r = f[0] - target
        r[1] = np.angle(np.exp(1j * r[1]))
        if np.all(np.abs(r) < 1e-6 * scale):
            break
        jac = (f[1:] - f[0]).T / step
        dx = np.linalg.lstsq(jac / scale[:, None], -r / scale, rcond=None)[0]
        x = x + np.clip(dx, -1.0, 1.0)
    return rest_deg + directions @ x


def aperture(
    model: HandModel, grip: Grip, seg: NDArray[np.float64]
) -> NDArray[np.float64]:
    """Thumb-index pad distance (n,) mm, alone (what the jaw needs)."""
    ff, th, _ = contacts(model, grip, seg, middle=False)
    return np.linalg.norm(ff - th, axis=1)


def tool_in_hand(
    model: HandModel,
    grip: Grip,
    seg: NDArray[np.float64],
    slip_rad: NDArray[np.float64],
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Tool rotation (n, 4) and origin (n, 3) in the hand frame."""
    q0, origin, phi, _ = grip_state(model, grip, seg)
    dphi = np.angle(np.exp(1j * (phi - np.radians(ROLL_ZERO_DEG))))
    # The handles cannot turn indefinitely in the grip: the roll saturates
    # smoothly (about +-45 degrees of line rotation) before a regrasp.
    roll = grip.roll_gain * _ROLL_LIMIT * np.tanh(dphi / _ROLL_LIMIT) + slip_rad
    q = qmul(q0, qaxis("x", roll))
    return q, origin


def jaw_from_aperture(aperture: NDArray[np.float64]) -> NDArray[np.float64]:
    """Jaw angle (deg, within [0, 30]) of the handles' spread (pad distance, mm)."""
    u = (aperture - HANDLE_CLOSED_MM) / (HANDLE_OPEN_MM - HANDLE_CLOSED_MM)
    return JAW_MAX_DEG * smoothstep(u)
