"""make_hand_tool_dataset: the quick path from the simulator to X, y, groups."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._checks import check_number
from .._quaternion import qcanonical, qconj, qexp, qmul
from ..dataset import TARGET_NAMES, TOOL_EULER_SEQ, Dataset
from ..hand import HandModel, default_hand_model
from ._kinematics import euler_of, segment_quaternions
from ._model import SessionModel
from ._params import _check_tasks, _draw_gauge
from ._random import as_generator, children
from ._session import _RNG_PARTS
from ._streams import IMUError
from ._surgeon import TASKS, Surgeon

__all__ = ["make_hand_tool_dataset"]


def make_hand_tool_dataset(
    *,
    n_sessions: int = 6,
    duration_s: float = 56.0,
    rate: float = 30.0,
    representation: str = "angles",
    random_state: Any = None,
    n_surgeons: int = 3,
    surgeons: Sequence[Surgeon] | None = None,
    tasks: Sequence[str] = TASKS,
    calibrated: bool = True,
    hand_model: HandModel | None = None,
    imu_noise_deg: float = 1.0,
    polaris_rotation_noise_deg: float = 0.1,
    mounting_deg: float = 10.0,
) -> Dataset:
    """Simulated glove -> tool data, ready for scikit-learn.

    Each session is one surgeon performing the tasks; the rows are the
    session sampled on a regular grid at ``rate``, with the same sensor
    noise the device streams of :func:`simulate_session` carry (IMU
    orientation errors; tracker noise on the tool pose; strain-gauge noise
    on the jaw) but no occlusions or clock problems: this is what a perfect
    alignment of a recorded session would give. The default, six sessions of
    56 s by three surgeons at 30 Hz, is about 10,000 rows, as in the study.

    Parameters
    ----------
    n_sessions : int, default=6
    duration_s : float, default=56.0
        Length of each session, seconds.
    rate : float, default=30.0
        Rows per second.
    representation : {"angles", "quaternions"}, default="angles"
        ``"angles"``: X holds the 15 joint angles (degrees) read from the
        noisy IMU quaternions. ``"quaternions"``: X holds the 48 quaternion
        columns (w, x, y, z per sensor, canonical ``w >= 0``), so that
        ``JointAngles()`` in a Pipeline turns them into exactly the
        ``"angles"`` X of the same ``random_state``.
    random_state : int, numpy Generator or None, default=None
    n_surgeons : int, default=3
        Surgeons drawn at random. Each records consecutive sessions: session
        ``k`` is performed by surgeon ``k * n_surgeons // n_sessions`` (by
        default two sessions each), so holding sessions out (``groups``)
        tests a new session of a surgeon seen in training, and holding
        surgeons out (``meta["rows"]["surgeon"]``) tests a new hand. Ignored
        when ``surgeons`` is given.
    surgeons : sequence of Surgeon or None, default=None
        Use these surgeons, assigned to sessions the same way
        (``surgeons[k * len(surgeons) // n_sessions]``).
    tasks : sequence of str, default=all three
        Tasks each session cycles through.
    calibrated : bool, default=True
        Only for ``"quaternions"``. True: each IMU's mounting on its segment
        is already removed by the session's static-pose calibration (the
        quaternions are segment orientations in the world, with sensor
        errors), so ``JointAngles()`` without a static pose recovers the
        joints and one Pipeline serves every session. False: raw sensor
        quaternions with per-session mounting offsets; the static-pose
        reference of session ``k`` is ``meta["static_pose"][k]`` (48
        columns) for ``JointAngles(static_pose=...)``, fitted per session.
    hand_model : HandModel or None, default=None
    imu_noise_deg : float, default=1.0
        RMS orientation error per IMU; most of it is shared by the whole
        glove and cancels in the joint angles (see :func:`simulate_session`).
    polaris_rotation_noise_deg : float, default=0.1
        RMS orientation noise of each marker.
    mounting_deg : float, default=10.0
        RMS IMU mounting offset (matters only for raw quaternions).

    Returns
    -------
    dataset : Dataset
        ``X``, ``y`` (roll, pitch, yaw, jaw in degrees), ``groups`` (session
        index), ``t`` (s since session start), ``y_true`` (noise-free
        targets) and ``meta`` (``session_names``, ``session_surgeon``,
        ``surgeons``, ``tool_euler_seq``, per-row ``rows["task"]`` and
        ``rows["surgeon"]``, ...).

    Examples
    --------
    >>> ds = make_hand_tool_dataset(n_sessions=2, duration_s=10.0, random_state=0)
    >>> ds.X.shape, ds.y.shape, ds.n_sessions
    ((600, 15), (600, 4), 2)
    >>> ds.target_names
    ('roll', 'pitch', 'yaw', 'jaw')
    >>> q = make_hand_tool_dataset(n_sessions=2, duration_s=10.0, random_state=0,
    ...                            representation="quaternions")
    >>> q.X.shape
    (600, 48)
    """
    check_number("n_sessions", n_sessions, low=1, inclusive=True, integer=True)
    check_number("duration_s", duration_s)
    check_number("rate", rate)
    for name, value in (
        ("imu_noise_deg", imu_noise_deg),
        ("polaris_rotation_noise_deg", polaris_rotation_noise_deg),
        ("mounting_deg", mounting_deg),
    ):
        check_number(name, value, inclusive=True)
    if representation not in ("angles", "quaternions"):
        raise ValueError(
            f"representation must be 'angles' or 'quaternions', got {representation!r}."
        )
    tasks = _check_tasks(tasks)
    hand_model = default_hand_model() if hand_model is None else hand_model
    if not isinstance(hand_model, HandModel):
        raise ValueError(f"hand_model must be a HandModel or None, got {hand_model!r}.")
    rng = as_generator(random_state)
    r_surgeons, r_sessions = rng.spawn(2)
    if surgeons is None:
        check_number("n_surgeons", n_surgeons, low=1, inclusive=True, integer=True)
        pool = [
            Surgeon.random(g, name=f"surgeon{k}")
            for k, g in enumerate(r_surgeons.spawn(int(n_surgeons)))
        ]
    else:
        pool = list(surgeons)
        if not pool or not all(isinstance(s, Surgeon) for s in pool):
            raise ValueError(
                f"surgeons must be a non-empty sequence of Surgeon, got {surgeons!r}."
            )

    parts: dict[str, list[NDArray[Any]]] = {
        k: [] for k in ("X", "y", "y_true", "t", "g", "task", "surgeon")
    }
    names, session_surgeon, static_poses = [], [], []
    for k, gen in enumerate(r_sessions.spawn(int(n_sessions))):
        who = k * len(pool) // int(n_sessions)
        out = _session_rows(
            hand_model,
            pool[who],
            tasks,
            float(duration_s),
            float(rate),
            gen,
            representation=representation,
            calibrated=calibrated,
            imu_noise_deg=float(imu_noise_deg),
            rotation_noise_deg=float(polaris_rotation_noise_deg),
            mounting_deg=float(mounting_deg),
        )
        n = out["X"].shape[0]
        for key in ("X", "y", "y_true", "t", "task"):
            parts[key].append(out[key])
        parts["g"].append(np.full(n, k, dtype=np.int64))
        parts["surgeon"].append(np.full(n, who, dtype=np.int64))
        names.append(out["name"])
        session_surgeon.append(who)
        static_poses.append(out["static_pose"])

    if representation == "angles":
        feature_names = hand_model.joint_names
    else:
        feature_names = hand_model.quaternion_feature_names
    meta: dict[str, Any] = {
        "source": "handtool.datasets.make_hand_tool_dataset",
        "rate": float(rate),
        "representation": representation,
        "calibrated": bool(calibrated) if representation == "quaternions" else None,
        "tool_euler_seq": TOOL_EULER_SEQ,
        "hand_model": hand_model.name,
        "session_names": names,
        "session_surgeon": session_surgeon,
        "surgeons": [s.to_dict() for s in pool],
        "task_names": list(tasks),
        "n_dropped": 0,
        "rows": {
            "task": np.concatenate(parts["task"]),
            "surgeon": np.concatenate(parts["surgeon"]),
        },
    }
    if representation == "quaternions" and not calibrated:
        meta["static_pose"] = np.stack(static_poses)
    return Dataset(
        X=np.concatenate(parts["X"]),
        y=np.concatenate(parts["y"]),
        groups=np.concatenate(parts["g"]),
        t=np.concatenate(parts["t"]),
        feature_names=feature_names,
        target_names=TARGET_NAMES,
        y_true=np.concatenate(parts["y_true"]),
        meta=meta,
    )


def _session_rows(
    hand_model: HandModel,
    surgeon: Surgeon,
    tasks: tuple[str, ...],
    duration_s: float,
    rate: float,
    gen: np.random.Generator,
    *,
    representation: str,
    calibrated: bool,
    imu_noise_deg: float,
    rotation_noise_deg: float,
    mounting_deg: float,
) -> dict[str, Any]:
    """One session's rows: the model read on the grid, plus sensor noise."""
    rng = children(gen, (*_RNG_PARTS, "name"))
    model = SessionModel(
        hand_model, surgeon, tasks, duration_s, rng, mounting_deg=mounting_deg
    )
    t = np.arange(int(np.floor(duration_s * rate + 1e-9))) / rate
    kin = model.kinematics(t)
    n, ns = t.shape[0], hand_model.n_sensors

    # IMU errors, as in the device streams (world frame, mostly shared).
    r_error, r_cal = rng["imu"].spawn(2)
    error = IMUError(r_error, ns, duration_s, imu_noise_deg)
    seg = qmul(error(t), kin["segments"])
    sd = error.sd
    # A static-pose calibration averages a couple of seconds of slow error:
    # a small residual rotation per sensor stays (the hand's is the reference).
    residual = qexp(sd[1] / np.sqrt(2.0) * r_cal.standard_normal((ns, 3)))
    residual[model._hand] = (1.0, 0.0, 0.0, 0.0)
    calibrated_q = qcanonical(qmul(seg, residual[None]))
    static0 = segment_quaternions(
        hand_model, np.zeros((1, hand_model.n_joints)), model.motion.q_flat[None]
    )[0]
    static_pose = qcanonical(qmul(static0, model.imu_mounting)).reshape(-1)
    if representation == "angles":
        X = hand_model.joint_angles(calibrated_q)
    elif calibrated:
        X = calibrated_q.reshape(n, 4 * ns)
    else:
        X = qcanonical(qmul(seg, model.imu_mounting[None])).reshape(n, 4 * ns)

    # Targets as the tracker and the calibrated gauge would measure them.
    p = rng["polaris"]
    sd_rot = np.radians(rotation_noise_deg) / np.sqrt(3.0)
    noise_w = qexp(p.normal(0.0, sd_rot, (n, 3)))
    noise_t = qexp(p.normal(0.0, sd_rot, (n, 3)))
    rel = qmul(qmul(qconj(noise_w), kin["rel_q"]), noise_t)
    angles = euler_of(rel, TOOL_EULER_SEQ)
    gauge = _draw_gauge(rng["gauge"])
    counts = np.round(
        gauge.counts(kin["jaw"]) + gauge.noise_counts * rng["hx711"].standard_normal(n)
    )
    jaw = gauge.jaw(counts)
    y_true = np.column_stack([kin["tool_angles"], kin["jaw"]])
    uid = int(rng["name"].integers(0, 2**32))
    return {
        "X": X,
        "y": np.column_stack([angles, jaw]),
        "y_true": y_true,
        "t": t,
        "task": model.motion.task_index(t),
        "name": f"sim-{uid:08x}",
        "static_pose": static_pose,
    }
