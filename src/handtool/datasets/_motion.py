"""Hand and forearm motion of a simulated surgeon, readable at any instant.

Joint angles are a task-dependent rest posture plus a few latent motor
synergies (driven by smooth random motion and by the task's rhythms), small
independent motion per joint and physiological tremor, softly held inside
the joints' physiological ranges. The forearm carries the hand through the
world with its own slow motion and task rhythms (pronation while suturing,
small circles while knotting). Every slow signal is a B-spline over filtered
noise (:mod:`._signals`), so each device reads the motion at its own sample
instants.

A session may start with a static pose (hand flat, fingers extended and
together, wrist neutral: every joint exactly zero), the pose a static-pose
calibration captures, then blends into the task motion while the tool is
picked up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .._quaternion import qaxis, qconj, qexp, qlog, qmul
from ..hand import HandModel
from ._signals import (
    UniformSpline,
    lowpass_noise,
    n_control_points,
    smoothstep,
    soft_clip,
)
from ._surgeon import SYNERGY_NAMES, Surgeon

KNOT_S = 0.05
_N_SYN = len(SYNERGY_NAMES)
_SYN = {name: k for k, name in enumerate(SYNERGY_NAMES)}

# Channel layout of the motion spline.
_C_SYN = slice(0, _N_SYN)
_C_WRIST = slice(_N_SYN, _N_SYN + 2)
_C_IND = slice(_N_SYN + 2, _N_SYN + 17)
_C_FROT = slice(_N_SYN + 17, _N_SYN + 20)
_C_FPOS = slice(_N_SYN + 20, _N_SYN + 23)
_C_SLIP = _N_SYN + 23
_C_TREM = slice(_N_SYN + 24, _N_SYN + 28)
_C_TASK0 = _N_SYN + 28

# Standard deviations of the random (non-rhythmic) motion.
_SYN_STD = np.array([0.9, 0.8, 0.6, 0.5, 0.5])
_WRIST_STD_DEG = np.array([6.0, 3.5])
_FOREARM_ROT_STD_DEG = np.array([6.0, 5.0, 5.0])
_FOREARM_POS_STD_MM = np.array([15.0, 15.0, 10.0])

# World frame: x forward (towards the camera), y to the surgeon's left, z up;
# the origin is the nominal wrist position over the operating site.
_FLAT_YAW_DEG = 10.0
_TASK_PITCH_DEG = 25.0  # forearm tilted down towards the site
_TASK_ROLL_DEG = 35.0  # semi-supinated for the pencil grip
_FLAT_POSITION_MM = np.array([-40.0, 30.0, -60.0])


@dataclass(frozen=True)
class Rhythm:
    """``value = offset + amp * shape(harmonic * phase + phase0)`` on one target.

    ``target`` is ``"syn:<synergy>"``, a joint name, ``"rot:x|y|z"`` (forearm
    rotation, degrees) or ``"pos:x|y|z"`` (forearm position, mm). ``power`` 0
    is a sine; a positive power is a raised-cosine pulse ``((1-cos)/2)**power``
    (narrower for larger powers).
    """

    target: str
    amp: float
    harmonic: float = 1.0
    phase0: float = 0.0
    power: float = 0.0
    offset: float = 0.0

    def __call__(self, phase: NDArray[np.float64]) -> NDArray[np.float64]:
        arg = self.harmonic * phase + self.phase0
        if self.power == 0:
            return self.offset + self.amp * np.sin(arg)
        return self.offset + self.amp * (0.5 - 0.5 * np.cos(arg)) ** self.power


@dataclass(frozen=True)
class TaskSpec:
    """Tempo, posture and rhythms of one surgical task."""

    name: str
    freq_hz: float
    rest_offset: dict[str, float]
    rhythms: tuple[Rhythm, ...]


TASK_SPECS: dict[str, TaskSpec] = {
    # Jaw open/close at about 1 Hz, a little wrist flexion with each cut.
    "cutting": TaskSpec(
        "cutting",
        0.9,
        {"wr_j1": -5.0, "ff_j3": 3.0},
        (
            Rhythm("syn:pinch", 2.6, power=1.5, offset=-0.7),
            Rhythm("syn:tilt", 0.4),
            Rhythm("wr_j1", 4.0, phase0=0.3),
            Rhythm("pos:x", 3.0),
        ),
    ),
    # Needle driven along its curve by rolling the instrument between thumb
    # and index, with some forearm pronation/supination; the jaw opens
    # briefly once a stitch to release and regrasp the needle.
    "suturing": TaskSpec(
        "suturing",
        0.22,
        {"wr_j2": 3.0},
        (
            Rhythm("rot:x", 28.0),
            Rhythm("wr_j2", 7.0, phase0=0.5),
            Rhythm("syn:roll", 2.0, phase0=1.0),
            Rhythm("syn:pinch", 2.4, power=6.0, phase0=np.pi, offset=-0.8),
            Rhythm("syn:tilt", 0.5, phase0=2.0),
            Rhythm("pos:z", 8.0),
        ),
    ),
    # Instrument tie: small wrist and forearm circles to wrap the thread, the
    # instrument rolled to and fro between the fingers, the jaw grasping the
    # free end every other loop.
    "knotting": TaskSpec(
        "knotting",
        0.65,
        {"wr_j1": 5.0},
        (
            Rhythm("wr_j1", 9.0),
            Rhythm("wr_j2", 6.0, phase0=0.5 * np.pi),
            Rhythm("pos:y", 12.0),
            Rhythm("pos:z", 8.0, phase0=0.5 * np.pi),
            Rhythm("rot:x", 8.0, phase0=1.0),
            Rhythm("syn:roll", 1.0, harmonic=2.0),
            Rhythm("syn:pinch", 2.2, harmonic=0.5, power=4.0, offset=-0.6),
        ),
    ),
}


def _mix(a: NDArray[np.float64], b: NDArray[np.float64]) -> NDArray[np.float64]:
    """``a @ b`` for a thin ``a`` (n, k <= 5), without BLAS.

    A BLAS call per small product is slower than k fused multiply-adds, and
    a multi-threaded BLAS contending for one core is slower still.
    """
    out = a[:, :1] * b[0]
    for k in range(1, a.shape[1]):
        out += a[:, k : k + 1] * b[k]
    return out


def _axis_index(target: str) -> int:
    return "xyz".index(target.split(":", 1)[1])


class Motion:
    """The continuous-time motion of one session.

    Parameters
    ----------
    hand_model : HandModel
    surgeon : Surgeon
    tasks : tuple of str
    duration_s : float
    rng : numpy Generator
    static_pose_s, transition_s : float
        Length of the static pose at the start and of the blend into the
        task motion; the tool is held from ``static_pose_s + transition_s``.
    """

    def __init__(
        self,
        hand_model: HandModel,
        surgeon: Surgeon,
        tasks: tuple[str, ...],
        duration_s: float,
        rng: np.random.Generator,
        *,
        static_pose_s: float = 0.0,
        transition_s: float = 1.0,
    ) -> None:
        self.hand_model = hand_model
        self.surgeon = surgeon
        self.tasks = tuple(tasks)
        self.duration_s = float(duration_s)
        self.static_pose_s = float(static_pose_s)
        self.transition_s = float(transition_s) if static_pose_s > 0 else 0.0
        self.hold_from_s = self.static_pose_s + self.transition_s
        names = hand_model.joint_names
        self._joint_col = {n: i for i, n in enumerate(names)}
        lo, hi = hand_model.joint_ranges.T
        self._lo, self._hi = lo, hi
        self.task_specs = tuple(TASK_SPECS[t] for t in self.tasks)

        m = n_control_points(self.duration_s + 1.0, KNOT_S)
        rate = 1.0 / KNOT_S
        speed = surgeon.speed
        n_tasks = len(self.tasks)
        coef = np.empty((m, _C_TASK0 + 2 * n_tasks))
        coef[:, _C_SYN] = lowpass_noise(
            rng, m, _N_SYN, rate=rate, cutoff_hz=0.5 * speed
        )
        coef[:, _C_WRIST] = lowpass_noise(rng, m, 2, rate=rate, cutoff_hz=0.4 * speed)
        coef[:, _C_IND] = lowpass_noise(rng, m, 15, rate=rate, cutoff_hz=0.7 * speed)
        coef[:, _C_FROT] = lowpass_noise(rng, m, 3, rate=rate, cutoff_hz=0.25 * speed)
        coef[:, _C_FPOS] = lowpass_noise(rng, m, 3, rate=rate, cutoff_hz=0.2 * speed)
        slip_cut = 1.0 / (2.0 * np.pi * surgeon.slip_tau_s)
        coef[:, _C_SLIP] = lowpass_noise(
            rng, m, 1, rate=rate, cutoff_hz=slip_cut, order=1
        )[:, 0]
        coef[:, _C_TREM] = lowpass_noise(rng, m, 4, rate=rate, cutoff_hz=1.0)
        knots = (np.arange(m) - 1) * KNOT_S
        self.segments = self._timeline(rng)
        coef[:, _C_TASK0 : _C_TASK0 + n_tasks] = self._task_weights(knots)
        for k, spec in enumerate(self.task_specs):
            f = (
                spec.freq_hz
                * speed
                * (
                    1.0
                    + 0.15 * lowpass_noise(rng, m, 1, rate=rate, cutoff_hz=0.1)[:, 0]
                )
            )
            phase0 = rng.uniform(0.0, 2.0 * np.pi)
            coef[:, _C_TASK0 + n_tasks + k] = (
                phase0 + 2.0 * np.pi * np.cumsum(np.maximum(f, 0.05)) * KNOT_S
            )
        self.spline = UniformSpline(coef, KNOT_S, t0=0.0)
        self._n_tasks = n_tasks

        # Tremor: two sources (fingers; thumb and wrist) mixed into the joints.
        mix = np.zeros((15, 2))
        mix[:8, 0] = 1.0
        mix[8:, 1] = 1.0
        mix *= np.exp(0.3 * rng.standard_normal((15, 2)))
        mix[:, ::-1] += 0.3 * mix  # some cross-talk
        self._tremor_mix = (
            surgeon.tremor_deg * mix / np.linalg.norm(mix, axis=1, keepdims=True)
        )
        self._syn = surgeon.synergies * (
            surgeon.motion_deg * surgeon.synergy_scale * _SYN_STD
        )
        rest = np.empty((n_tasks, 15))
        for k, spec in enumerate(self.task_specs):
            rest[k] = surgeon.rest_posture_deg
            for joint, value in spec.rest_offset.items():
                rest[k, self._joint_col[joint]] += value
        self._rest = rest

        flat = qaxis("z", np.radians(_FLAT_YAW_DEG))
        task = qmul(
            flat,
            qmul(
                qaxis("y", np.radians(_TASK_PITCH_DEG)),
                qaxis("x", np.radians(_TASK_ROLL_DEG)),
            ),
        )
        self.q_flat = flat
        self.q_task = task
        self._v_task = qlog(qmul(qconj(flat), task))

    # ------------------------------------------------------------ timeline
    def _timeline(self, rng: np.random.Generator) -> list[tuple[float, float, int]]:
        """Task segments (start, end, task index) covering the session."""
        n = len(self.tasks)
        segs: list[tuple[float, float, int]] = []
        t = self.hold_from_s
        order = list(rng.permutation(n))
        k = 0
        while True:
            length = rng.uniform(12.0, 30.0) if n > 1 else np.inf
            end = t + length
            segs.append((t, end, int(order[k % n])))
            k += 1
            if k % n == 0:
                order = list(rng.permutation(n))
            if end >= self.duration_s:
                break
            t = end
        first, *_ = segs
        segs[0] = (-np.inf, first[1], first[2])
        segs[-1] = (segs[-1][0], np.inf, segs[-1][2])
        return segs

    def _task_weights(
        self, t: NDArray[np.float64], fade_s: float = 2.0
    ) -> NDArray[np.float64]:
        w = np.zeros((t.shape[0], len(self.tasks)))
        for start, end, k in self.segments:
            up = smoothstep((t - start) / fade_s + 0.5) if np.isfinite(start) else 1.0
            down = smoothstep((t - end) / fade_s + 0.5) if np.isfinite(end) else 0.0
            w[:, k] += up - down
        return w

    def task_index(self, t: NDArray[np.float64]) -> NDArray[np.int64]:
        """Index (into ``tasks``) of the task performed at each instant."""
        ends = np.array([end for _, end, _ in self.segments[:-1]])
        which = np.searchsorted(ends, t, side="right")
        return np.array([k for _, _, k in self.segments], dtype=np.int64)[which]

    # ---------------------------------------------------------- evaluation
    def blend(self, t: NDArray[np.float64]) -> NDArray[np.float64]:
        """0 during the static pose, 1 once the task motion runs."""
        if self.static_pose_s <= 0:
            return np.ones_like(t)
        return smoothstep((t - self.static_pose_s) / self.transition_s)

    def held(self, t: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Whether the tool is in the hand at each instant."""
        return t >= self.hold_from_s

    def evaluate(
        self, t: NDArray[np.float64], *, joints_only: bool = False, tremor: bool = True
    ) -> dict[str, NDArray[np.float64]]:
        """Motion at instants ``t`` (s): joints, forearm pose, slip, task weights.

        ``tremor=False`` leaves the physiological tremor out of the joints
        (what the jaw, behind the handles' friction, responds to).
        """
        t = np.asarray(t, dtype=np.float64)
        s = self.spline(t)
        nt = self._n_tasks
        weights = s[:, _C_TASK0 : _C_TASK0 + nt]
        weights = np.clip(weights, 0.0, None)
        weights /= np.maximum(weights.sum(axis=1, keepdims=True), 1e-12)
        phases = s[:, _C_TASK0 + nt : _C_TASK0 + 2 * nt]

        syn = s[:, _C_SYN].copy()
        joints = _mix(weights, self._rest)
        joints[:, 13:15] += s[:, _C_WRIST] * _WRIST_STD_DEG * self.surgeon.motion_deg
        rot = s[:, _C_FROT] * _FOREARM_ROT_STD_DEG
        pos = s[:, _C_FPOS] * _FOREARM_POS_STD_MM
        for k, spec in enumerate(self.task_specs):
            wk = weights[:, k]
            if not np.any(wk):
                continue
            for r in spec.rhythms:
                if joints_only and r.target[:4] in ("rot:", "pos:"):
                    continue
                value = wk * r(phases[:, k])
                kind, _, name = r.target.partition(":")
                if kind == "syn":
                    syn[:, _SYN[name]] += value
                elif kind == "rot":
                    rot[:, _axis_index(r.target)] += value
                elif kind == "pos":
                    pos[:, _axis_index(r.target)] += value
                else:
                    joints[:, self._joint_col[r.target]] += value
        joints += _mix(syn, self._syn.T)
        joints += s[:, _C_IND] * self.surgeon.independent_deg
        trem = s[:, _C_TREM]
        wt = 2.0 * np.pi * self.surgeon.tremor_hz * t
        c, sn = np.cos(wt)[:, None], np.sin(wt)[:, None]
        sources = trem[:, 0::2] * c - trem[:, 1::2] * sn
        if tremor:
            joints += _mix(sources, self._tremor_mix.T)
        b = self.blend(t)
        joints = b[:, None] * soft_clip(joints, self._lo, self._hi)
        if joints_only:
            return {"joints": joints}
        rot += 0.2 * self.surgeon.tremor_deg * sources[:, :1]
        if np.all(b == 1.0):  # past the pick-up: no blend from the flat pose
            q_forearm = qmul(self.q_task, qexp(np.radians(rot)))
        else:
            q_forearm = qmul(
                qmul(self.q_flat, qexp(b[:, None] * self._v_task)),
                qexp(b[:, None] * np.radians(rot)),
            )
        p_forearm = (1.0 - b)[:, None] * _FLAT_POSITION_MM + b[:, None] * pos
        slip = s[:, _C_SLIP] * self.surgeon.slip_deg
        return {
            "joints": joints,
            "q_forearm": q_forearm,
            "p_forearm": p_forearm,
            "slip_deg": slip,
            "task_weights": weights,
        }

    def joints(
        self, t: NDArray[np.float64], *, tremor: bool = True
    ) -> NDArray[np.float64]:
        """Joint angles only (deg)."""
        return self.evaluate(t, joints_only=True, tremor=tremor)["joints"]
