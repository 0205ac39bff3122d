"""simulate_session: every device stream of one session plus its ground truth."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from numbers import Real
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..hand import HandModel, default_hand_model
from ..timeseries import Stream
from ._hardware import DeviceClock, JawGauge
from ._model import TOOL_EULER_SEQ, SessionModel
from ._random import as_generator, children
from ._streams import IMUOptions, hx711_stream, imu_stream, polaris_stream
from ._surgeon import TASKS, Surgeon

__all__ = ["SessionTruth", "SimulatedSession", "simulate_session"]

CLOCKS = ("board", "hx711", "polaris")
_RNG_PARTS = (
    "surgeon",
    "motion",
    "mounting",
    "clocks",
    "gauge",
    "imu_options",
    "imu",
    "hx711",
    "polaris",
)


class SessionTruth:
    """Noise-free ground truth of a simulated session.

    Arrays are on the common time base: the host's monotonic clock, shifted
    so that the session starts at 0 (``host_ns = host_t0_ns + t * 1e9``), on
    a regular grid at ``truth_rate``. They are computed on first access. Use
    :meth:`evaluate` for the same quantities at any other instants.

    Attributes
    ----------
    t : ndarray of shape (n,)
        Seconds since the session start.
    host_t0_ns : int
        Host monotonic time of ``t = 0``.
    joint_angles : ndarray of shape (n, n_joints)
        Degrees, in the hand model's joint order.
    segment_quaternions : ndarray of shape (n, n_sensors, 4)
        Segment-to-world orientations, (w, x, y, z), without mounting offsets
        or sensor errors (the world: x forward, y left, z up).
    tool_angles : ndarray of shape (n, 3)
        Tool roll, pitch, yaw relative to the wrist marker in degrees, Euler
        sequence :data:`TOOL_EULER_SEQ`; NaN while the tool is not held.
    jaw : ndarray of shape (n,)
        Jaw angle, degrees, within [0, 30].
    targets : ndarray of shape (n, 4)
        ``tool_angles`` and ``jaw`` side by side (roll, pitch, yaw, jaw).
    wrist_quaternion, tool_quaternion : ndarray of shape (n, 4)
        Marker orientations in the camera frame, (w, x, y, z).
    wrist_translation, tool_translation : ndarray of shape (n, 3)
        Marker positions in the camera frame, mm.
    relative_quaternion, relative_translation : ndarray
        The tool marker's pose in the wrist marker's frame,
        ``inv(P_W) * P_T``.
    held : ndarray of bool, shape (n,)
        Whether the tool is in the hand (false during the static pose and
        the pick-up).
    task : ndarray of int, shape (n,)
        Index into ``task_names`` of the task performed.
    task_weights : ndarray of shape (n, n_tasks)
        Blend of the tasks (they cross-fade over two seconds).
    slip_deg : ndarray of shape (n,)
        Roll slip of the tool in the grip, the part of the tool's roll the
        glove cannot see.
    clocks : dict of str to DeviceClock
        ``"board"``, ``"hx711"`` and ``"polaris"``.
    lag_s : float
        True glove-to-tracker lag: how much later the host receives a
        Polaris sample than a glove sample taken at the same instant
        (``clocks["polaris"].latency_s - clocks["board"].latency_s``).
    grip_lag_s : float
        The tool follows the fingers this much later (grip compliance); a
        physical lag, not a clock one.
    jaw_gauge : JawGauge
        The true jaw -> HX711 counts mapping.
    sample_times : dict of str to ndarray
        True instant of every sample of each stream (for HX711 the middle of
        its conversion period).
    imu_mounting : ndarray of shape (n_sensors, 4)
        Each IMU's sensor-to-segment rotation (identity for the hand IMU,
        which defines the anatomical axes).
    imu_heading_deg, imu_heading_drift_deg_per_min : ndarray of shape (n_sensors,)
        IMU mode only (zeros in NDOF): each sensor's yaw reference offset
        about world z and its drift.
    static_pose : ndarray of shape (4 * n_sensors,) or None
        The raw quaternions a perfect static-pose capture would give (the
        reference :class:`handtool.preprocessing.JointAngles` takes as
        ``static_pose``); None without a static pose.
    static_pose_s, hold_from_s : float
        End of the static pose; instant the tool is in the hand.
    wrist_marker_rotation, wrist_marker_offset_mm, tool_marker_offset_mm
        Marker mountings (marker-to-forearm rotation; offsets in the forearm
        and tool frames).
    camera_rotation, camera_position_mm
        The camera's pose in the world (camera-to-world).
    surgeon : Surgeon
    task_names : tuple of str
    """

    def __init__(
        self,
        model: SessionModel,
        *,
        truth_rate: float,
        host_t0_ns: int,
        clocks: dict[str, DeviceClock],
        jaw_gauge: JawGauge,
        sample_times: dict[str, NDArray[np.float64]],
        static_pose: NDArray[np.float64] | None,
        imu_options: IMUOptions,
    ) -> None:
        self._model = model
        self.t = np.arange(0.0, model.duration_s, 1.0 / truth_rate)
        self.truth_rate = float(truth_rate)
        self.host_t0_ns = int(host_t0_ns)
        self.clocks = dict(clocks)
        self.lag_s = float(clocks["polaris"].latency_s - clocks["board"].latency_s)
        self.grip_lag_s = float(model.surgeon.grip_lag_s)
        self.jaw_gauge = jaw_gauge
        self.sample_times = dict(sample_times)
        self.static_pose = static_pose
        self.static_pose_s = float(model.motion.static_pose_s)
        self.hold_from_s = float(model.motion.hold_from_s)
        self.imu_mounting = model.imu_mounting.copy()
        self.imu_heading_deg = imu_options.heading_deg.copy()
        self.imu_heading_drift_deg_per_min = (
            imu_options.heading_drift_deg_per_min.copy()
        )
        self.wrist_marker_rotation = model.wrist_marker_rotation.copy()
        self.wrist_marker_offset_mm = model.wrist_marker_offset_mm.copy()
        self.tool_marker_offset_mm = model.tool_marker_offset_mm.copy()
        self.camera_rotation = model.camera_rotation.copy()
        self.camera_position_mm = model.camera_position_mm.copy()
        self.surgeon = model.surgeon
        self.task_names = model.motion.tasks

    def __repr__(self) -> str:
        return f"SessionTruth(n={self.t.shape[0]}, rate={self.truth_rate:g} Hz, lag_s={self.lag_s:.4f})"

    def evaluate(self, t: ArrayLike) -> dict[str, NDArray[Any]]:
        """The ground truth at any instants ``t`` (s, common time base).

        Returns
        -------
        truth : dict
            Keys ``joint_angles``, ``segment_quaternions``, ``tool_angles``,
            ``jaw``, ``targets``, ``wrist_quaternion``, ``wrist_translation``,
            ``tool_quaternion``, ``tool_translation``,
            ``relative_quaternion``, ``relative_translation``, ``held``,
            ``task``, ``task_weights``, ``slip_deg``, as the attributes.
        """
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        k = self._model.kinematics(t)
        return {
            "joint_angles": k["joints"],
            "segment_quaternions": k["segments"],
            "tool_angles": k["tool_angles"],
            "jaw": k["jaw"],
            "targets": np.column_stack([k["tool_angles"], k["jaw"]]),
            "wrist_quaternion": k["wrist_q"],
            "wrist_translation": k["wrist_p"],
            "tool_quaternion": k["tool_q"],
            "tool_translation": k["tool_p"],
            "relative_quaternion": k["rel_q"],
            "relative_translation": k["rel_p"],
            "held": k["held"],
            "task": self._model.motion.task_index(t),
            "task_weights": k["task_weights"],
            "slip_deg": k["slip_deg"],
        }

    @cached_property
    def _grid(self) -> dict[str, NDArray[Any]]:
        return self.evaluate(self.t)

    joint_angles = property(lambda self: self._grid["joint_angles"])
    segment_quaternions = property(lambda self: self._grid["segment_quaternions"])
    tool_angles = property(lambda self: self._grid["tool_angles"])
    jaw = property(lambda self: self._grid["jaw"])
    targets = property(lambda self: self._grid["targets"])
    wrist_quaternion = property(lambda self: self._grid["wrist_quaternion"])
    wrist_translation = property(lambda self: self._grid["wrist_translation"])
    tool_quaternion = property(lambda self: self._grid["tool_quaternion"])
    tool_translation = property(lambda self: self._grid["tool_translation"])
    relative_quaternion = property(lambda self: self._grid["relative_quaternion"])
    relative_translation = property(lambda self: self._grid["relative_translation"])
    held = property(lambda self: self._grid["held"])
    task = property(lambda self: self._grid["task"])
    task_weights = property(lambda self: self._grid["task_weights"])
    slip_deg = property(lambda self: self._grid["slip_deg"])


@dataclass(eq=False)
class SimulatedSession:
    """Every device stream of a simulated session, and its ground truth.

    Attributes
    ----------
    streams : dict of str to Stream
        ``"imu"``, ``"hx711"`` and ``"polaris"``, with the fields documented
        in :mod:`handtool.timeseries`; each sample's ``host_ns`` is the
        simulated host receipt time and its ``counter`` the device's own
        (board frame sequence number, HX711 sample number, NDI frame
        number).
    truth : SessionTruth
    hand_model : HandModel
    surgeon : Surgeon
    params : dict
        The resolved parameters of the simulation (plain data).
    """

    streams: dict[str, Stream]
    truth: SessionTruth
    hand_model: HandModel
    surgeon: Surgeon
    params: dict[str, Any] = field(default_factory=dict)

    def __repr__(self) -> str:
        sizes = ", ".join(f"{k}={len(v)}" for k, v in self.streams.items())
        return f"SimulatedSession({self.params.get('duration_s', '?')} s, {sizes})"

    @property
    def duration_s(self) -> float:
        """Length of the session, seconds."""
        return float(self.params["duration_s"])


def _check_positive(name: str, value: Any, *, allow_zero: bool = False) -> float:
    ok = isinstance(value, Real) and not isinstance(value, bool) and np.isfinite(value)
    ok = ok and (value >= 0 if allow_zero else value > 0)
    if not ok:
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be a finite number {bound}, got {value!r}.")
    return float(value)


def _check_tasks(tasks: Any) -> tuple[str, ...]:
    if isinstance(tasks, str):
        tasks = (tasks,)
    tasks = tuple(tasks)
    unknown = [t for t in tasks if t not in TASKS]
    if not tasks or unknown:
        raise ValueError(
            f"tasks must be a non-empty selection of {TASKS!r}, got {tasks!r}."
        )
    if len(set(tasks)) != len(tasks):
        raise ValueError(f"tasks must not repeat a task, got {tasks!r}.")
    return tasks


def _clock_overrides(name: str, value: Mapping[str, float] | None) -> dict[str, float]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ValueError(
            f"{name} must be a mapping of device to value, e.g. {{'board': 25.0}}, got {value!r}."
        )
    unknown = sorted(set(value) - set(CLOCKS))
    if unknown:
        raise ValueError(
            f"{name} has unknown devices {unknown!r}; known: {list(CLOCKS)!r}."
        )
    out = {}
    for k, v in value.items():
        if not (isinstance(v, Real) and np.isfinite(v)):
            raise ValueError(f"{name}[{k!r}] must be a finite number, got {v!r}.")
        out[k] = float(v)
    return out


def _draw_clocks(
    rng: np.random.Generator,
    rates: dict[str, float],
    offset: dict[str, float],
    drift: dict[str, float],
    latency: dict[str, float],
    jitter: dict[str, float],
) -> dict[str, DeviceClock]:
    # Draw every default, then apply overrides, so an override leaves the
    # other devices' draws unchanged.
    drawn = {
        "board": {
            "offset_s": rng.uniform(2.0, 30.0),
            "drift_ppm": rng.normal(0.0, 30.0),
            "latency_s": 0.003,
            "jitter_s": 4e-4,
        },
        "hx711": {
            "offset_s": rng.uniform(2.0, 30.0),
            "drift_ppm": float(np.clip(rng.normal(0.0, 2000.0), -5000.0, 5000.0)),
            "latency_s": 0.0,
            "jitter_s": 0.0,
        },
        "polaris": {
            "offset_s": rng.uniform(100.0, 10000.0),
            "drift_ppm": rng.normal(0.0, 20.0),
            "latency_s": 0.020,
            "jitter_s": 1.5e-3,
        },
    }
    out = {}
    for name in CLOCKS:
        p = drawn[name]
        for key, over in (
            ("offset_s", offset),
            ("drift_ppm", drift),
            ("latency_s", latency),
            ("jitter_s", jitter),
        ):
            if name in over:
                p[key] = over[name]
        if p["latency_s"] < 0 or p["jitter_s"] < 0:
            raise ValueError(
                f"latency_s and jitter_s of {name!r} must be >= 0, got {p['latency_s']!r} and {p['jitter_s']!r}."
            )
        if p["jitter_s"] > p["latency_s"] and name != "hx711":
            raise ValueError(
                f"jitter_s[{name!r}]={p['jitter_s']!r} exceeds latency_s[{name!r}]={p['latency_s']!r}; "
                "the receipt delay would often be negative. Raise the latency or lower the jitter."
            )
        out[name] = DeviceClock(
            name, rates[name], **{k: float(v) for k, v in p.items()}
        )
    return out


def _draw_gauge(rng: np.random.Generator) -> JawGauge:
    sign = 1.0 if rng.random() < 0.5 else -1.0
    return JawGauge(
        offset=float(rng.uniform(-300_000.0, 300_000.0)),
        gain=float(sign * rng.uniform(1800.0, 3500.0)),
        nonlinearity=float(rng.uniform(-0.08, 0.08)),
        noise_counts=float(rng.uniform(15.0, 40.0)),
    )


def simulate_session(
    *,
    surgeon: Surgeon | None = None,
    tasks: Sequence[str] = TASKS,
    duration_s: float = 60.0,
    random_state: Any = None,
    board_rate: float = 100.0,
    hx711_rate: int = 80,
    polaris_rate: float = 60.0,
    imu_mode: str = "ndof",
    hand_model: HandModel | None = None,
    static_pose_s: float = 2.0,
    truth_rate: float = 100.0,
    imu_noise_deg: float = 1.0,
    imu_dropout_per_min: float = 0.05,
    magnetic_jumps_per_min: float = 0.0,
    mounting_deg: float = 10.0,
    polaris_translation_noise_mm: float = 0.25,
    polaris_rotation_noise_deg: float = 0.1,
    occlusion_per_min: float | tuple[float, float] = (1.0, 4.0),
    occlusion_median_s: float = 0.3,
    clock_offset_s: Mapping[str, float] | None = None,
    clock_drift_ppm: Mapping[str, float] | None = None,
    latency_s: Mapping[str, float] | None = None,
    jitter_s: Mapping[str, float] | None = None,
    jaw_gauge: JawGauge | None = None,
    host_t0_ns: int | None = None,
) -> SimulatedSession:
    """Simulate one recording session at the device level.

    A surgeon performs the tasks with a needle holder in the three-finger
    grip while wearing the 12-IMU glove; the board streams the IMUs and the
    jaw's strain gauge, the Polaris tracks a wrist marker and a tool marker.
    Each device samples on its own clock; ``host_ns`` of each sample is when
    the host would have received it. The session starts with a static pose
    (hand flat, every joint zero, tool not yet in the hand, jaw closed).

    Parameters
    ----------
    surgeon : Surgeon or None, default=None
        Who operates; ``None`` draws one from ``random_state``.
    tasks : sequence of {"cutting", "suturing", "knotting"}, default=all three
        Tasks performed in segments of 12-30 s, in random order, cross-fading.
    duration_s : float, default=60.0
        Session length in seconds.
    random_state : int, numpy Generator or None, default=None
        Everything is a deterministic function of it. Parts of the simulation
        draw from independent child generators, so changing, say,
        ``hx711_rate`` leaves the motion and the other streams unchanged.
    board_rate : float, default=100.0
        Glove frame rate (BNO055 fusion output, at most 100 Hz).
    hx711_rate : {10, 80}, default=80
        HX711 samples per second (its RATE pin), from its own oscillator.
    polaris_rate : float, default=60.0
        Camera frame rate (Polaris: 60 Hz).
    imu_mode : {"ndof", "imu"}, default="ndof"
        BNO055 fusion mode. ``"imu"`` gives each sensor an arbitrary heading
        about the vertical, drifting slowly (what a static pose with
        ``JointAngles(offset="heading")`` must absorb).
    hand_model : HandModel or None, default=None
        Joint definitions; must have the default glove's 12 sensor names.
    static_pose_s : float, default=2.0
        Static pose at the start (0: none); then one second of pick-up.
    truth_rate : float, default=100.0
        Rate of the ground-truth grid.
    imu_noise_deg : float, default=1.0
        RMS orientation error of each IMU (70 % of the variance shared by
        the whole glove, slow; 20 % per sensor, slow; 10 % white).
    imu_dropout_per_min : float, default=0.05
        Per sensor: short read failures (1-5 frames, ``valid`` false,
        quaternion NaN).
    magnetic_jumps_per_min : float, default=0.0
        NDOF only: heading jumps of the sensors near the steel instrument,
        re-converging over about five seconds.
    mounting_deg : float, default=10.0
        RMS angle of each IMU's rotation on its segment, drawn per session.
    polaris_translation_noise_mm, polaris_rotation_noise_deg : float
        RMS marker pose noise, default 0.25 mm and 0.1 deg.
    occlusion_per_min : float or (float, float), default=(1.0, 4.0)
        Occlusion gaps per minute of the wrist and the tool marker.
    occlusion_median_s : float, default=0.3
        Median gap length (lognormal, 1 frame to 3 s).
    clock_offset_s, clock_drift_ppm, latency_s, jitter_s : mapping or None
        Per-device clock parameters (keys ``"board"``, ``"hx711"``,
        ``"polaris"``) overriding the random draws (offsets of seconds to
        hours, drifts of tens of ppm, HX711 oscillator within 0.5 %,
        latencies 3 ms board and 20 ms Polaris, jitters 0.4 and 1.5 ms).
    jaw_gauge : JawGauge or None, default=None
        The strain-gauge mapping; ``None`` draws one.
    host_t0_ns : int or None, default=None
        Host monotonic time of the session start; ``None`` draws one.

    Returns
    -------
    session : SimulatedSession

    Examples
    --------
    >>> session = simulate_session(duration_s=5.0, random_state=0)
    >>> sorted(session.streams)
    ['hx711', 'imu', 'polaris']
    >>> session.streams["imu"]["quaternion"].shape[1:]
    (12, 4)
    >>> bool(np.all((session.truth.jaw >= 0) & (session.truth.jaw <= 30)))
    True
    """
    duration = _check_positive("duration_s", duration_s)
    board_rate = _check_positive("board_rate", board_rate)
    polaris_rate = _check_positive("polaris_rate", polaris_rate)
    truth_rate = _check_positive("truth_rate", truth_rate)
    if hx711_rate not in (10, 80):
        raise ValueError(
            f"hx711_rate must be 10 or 80 (the HX711's two rates), got {hx711_rate!r}."
        )
    if imu_mode not in ("ndof", "imu"):
        raise ValueError(f"imu_mode must be 'ndof' or 'imu', got {imu_mode!r}.")
    tasks = _check_tasks(tasks)
    static_pose_s = _check_positive("static_pose_s", static_pose_s, allow_zero=True)
    if static_pose_s + 1.0 >= duration and static_pose_s > 0:
        raise ValueError(
            f"static_pose_s={static_pose_s!r} plus the 1 s pick-up leaves nothing of "
            f"duration_s={duration_s!r}; lengthen the session or set static_pose_s=0."
        )
    for name, value in (
        ("imu_noise_deg", imu_noise_deg),
        ("imu_dropout_per_min", imu_dropout_per_min),
        ("magnetic_jumps_per_min", magnetic_jumps_per_min),
        ("mounting_deg", mounting_deg),
        ("polaris_translation_noise_mm", polaris_translation_noise_mm),
        ("polaris_rotation_noise_deg", polaris_rotation_noise_deg),
    ):
        _check_positive(name, value, allow_zero=True)
    occ = (
        (occlusion_per_min, occlusion_per_min)
        if isinstance(occlusion_per_min, Real)
        else tuple(occlusion_per_min)
    )
    if len(occ) != 2 or not all(
        isinstance(v, Real) and np.isfinite(v) and v >= 0 for v in occ
    ):
        raise ValueError(
            f"occlusion_per_min must be a rate >= 0 or a (wrist, tool) pair of them, got {occlusion_per_min!r}."
        )
    occlusion_median_s = _check_positive("occlusion_median_s", occlusion_median_s)
    if surgeon is not None and not isinstance(surgeon, Surgeon):
        raise ValueError(f"surgeon must be a Surgeon or None, got {surgeon!r}.")
    hand_model = default_hand_model() if hand_model is None else hand_model
    if not isinstance(hand_model, HandModel):
        raise ValueError(f"hand_model must be a HandModel or None, got {hand_model!r}.")
    overrides = [
        _clock_overrides(n, v)
        for n, v in (
            ("clock_offset_s", clock_offset_s),
            ("clock_drift_ppm", clock_drift_ppm),
            ("latency_s", latency_s),
            ("jitter_s", jitter_s),
        )
    ]

    rng = children(as_generator(random_state), _RNG_PARTS)
    if surgeon is None:
        surgeon = Surgeon.random(rng["surgeon"])
    model = SessionModel(
        hand_model,
        surgeon,
        tasks,
        duration,
        rng,
        static_pose_s=static_pose_s,
        mounting_deg=mounting_deg,
    )
    rates = {"board": board_rate, "hx711": float(hx711_rate), "polaris": polaris_rate}
    clocks = _draw_clocks(rng["clocks"], rates, *overrides)
    gauge = _draw_gauge(rng["gauge"])
    gauge = jaw_gauge if jaw_gauge is not None else gauge
    if host_t0_ns is None:
        host_t0_ns = int(rng["clocks"].integers(10**11, 10**13))
    ns = hand_model.n_sensors
    r = rng["imu_options"]
    heading = r.uniform(-180.0, 180.0, ns)
    heading_drift = r.normal(0.0, 0.5, ns)
    if imu_mode == "ndof":
        heading, heading_drift = np.zeros(ns), np.zeros(ns)
    options = IMUOptions(
        mode=imu_mode,
        noise_deg=float(imu_noise_deg),
        heading_deg=heading,
        heading_drift_deg_per_min=heading_drift,
        dropout_per_min=float(imu_dropout_per_min),
        magnetic_jumps_per_min=float(magnetic_jumps_per_min),
    )

    imu, imu_t, static_pose = imu_stream(
        model, clocks["board"], options, rng["imu"], host_t0_ns
    )
    hx, hx_t = hx711_stream(
        model, clocks["board"], clocks["hx711"], gauge, imu_t, imu.host_ns, rng["hx711"]
    )
    polaris, pol_t = polaris_stream(
        model,
        clocks["polaris"],
        rng["polaris"],
        host_t0_ns,
        translation_noise_mm=float(polaris_translation_noise_mm),
        rotation_noise_deg=float(polaris_rotation_noise_deg),
        occlusion_per_min=(float(occ[0]), float(occ[1])),
        occlusion_median_s=occlusion_median_s,
    )
    truth = SessionTruth(
        model,
        truth_rate=truth_rate,
        host_t0_ns=host_t0_ns,
        clocks=clocks,
        jaw_gauge=gauge,
        sample_times={"imu": imu_t, "hx711": hx_t, "polaris": pol_t},
        static_pose=static_pose.reshape(-1) if static_pose_s > 0 else None,
        imu_options=options,
    )
    params = {
        "duration_s": duration,
        "tasks": list(tasks),
        "board_rate": board_rate,
        "hx711_rate": int(hx711_rate),
        "polaris_rate": polaris_rate,
        "imu_mode": imu_mode,
        "static_pose_s": static_pose_s,
        "truth_rate": truth_rate,
        "imu_noise_deg": float(imu_noise_deg),
        "imu_dropout_per_min": float(imu_dropout_per_min),
        "magnetic_jumps_per_min": float(magnetic_jumps_per_min),
        "mounting_deg": float(mounting_deg),
        "polaris_translation_noise_mm": float(polaris_translation_noise_mm),
        "polaris_rotation_noise_deg": float(polaris_rotation_noise_deg),
        "occlusion_per_min": [float(occ[0]), float(occ[1])],
        "occlusion_median_s": occlusion_median_s,
        "tool_euler_seq": TOOL_EULER_SEQ,
        "surgeon": surgeon.to_dict(),
        "hand_model": hand_model.name,
    }
    return SimulatedSession(
        streams={"imu": imu, "hx711": hx, "polaris": polaris},
        truth=truth,
        hand_model=hand_model,
        surgeon=surgeon,
        params=params,
    )
