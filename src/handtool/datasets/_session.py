"""simulate_session: every device stream of one session plus its ground truth."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from numbers import Real
from typing import Any

import numpy as np

from .._checks import check_number
from ..dataset import TOOL_EULER_SEQ
from ..hand import HandModel, default_hand_model
from ..timeseries import Stream
from ._hardware import JawGauge
from ._model import SessionModel
from ._params import (
    _check_tasks,
    _clock_overrides,
    _draw_clocks,
    _draw_gauge,
)
from ._random import as_generator, children
from ._streams import IMUOptions, hx711_stream, imu_stream, polaris_stream
from ._surgeon import TASKS, Surgeon
from ._truth import SessionTruth

__all__ = ["SimulatedSession", "simulate_session"]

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

    Examples
    --------
    >>> session = simulate_session(duration_s=4.0, random_state=0)
    >>> imu = session.streams["imu"]
    >>> imu.counter[1] - imu.counter[0], imu["device_time_us"][1] - imu["device_time_us"][0]
    (np.int64(1), np.int64(10000))
    >>> session.streams["polaris"]["tool/quaternion"].shape[1]
    4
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
    duration = check_number("duration_s", duration_s)
    board_rate = check_number("board_rate", board_rate)
    polaris_rate = check_number("polaris_rate", polaris_rate)
    truth_rate = check_number("truth_rate", truth_rate)
    if hx711_rate not in (10, 80):
        raise ValueError(
            f"hx711_rate must be 10 or 80 (the HX711's two rates), got {hx711_rate!r}."
        )
    if imu_mode not in ("ndof", "imu"):
        raise ValueError(f"imu_mode must be 'ndof' or 'imu', got {imu_mode!r}.")
    tasks = _check_tasks(tasks)
    static_pose_s = check_number("static_pose_s", static_pose_s, inclusive=True)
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
        check_number(name, value, inclusive=True)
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
    occlusion_median_s = check_number("occlusion_median_s", occlusion_median_s)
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
