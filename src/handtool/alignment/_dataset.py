"""Training arrays from aligned sessions: the simulator's Dataset, from data."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from numbers import Real
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from .._quaternion import qcanonical, qconj, qmul, qto_euler
from ..calibration import static_pose_reference
from ..dataset import TARGET_NAMES, TOOL_EULER_SEQ, Dataset
from ..exceptions import AlignmentError, CalibrationError
from ..metrics import check_data
from ._clock import summarize
from ._resample import resample_linear, resample_orientation
from ._session import AlignedSession, align_session

__all__ = ["build_dataset", "to_dataset"]

REPRESENTATIONS = ("quaternions", "angles")


def _jaw_function(calibration: Any, where: str) -> Callable[[NDArray], NDArray]:
    """counts -> degrees from a JawCalibration, its dict, or a callable."""
    if calibration is None:
        raise CalibrationError(
            f"{where} has no jaw calibration, so HX711 counts cannot become jaw "
            "angles; pass jaw_calibration= (see handtool.calibration."
            "fit_jaw_calibration) or record with calibrations={'jaw': ...}.",
            missing="jaw",
        )
    if isinstance(calibration, Mapping):
        from ..calibration import JawCalibration

        calibration = JawCalibration.from_dict(dict(calibration))
    apply = getattr(calibration, "apply", None)
    if callable(apply):
        return apply
    if callable(calibration):
        return calibration
    raise CalibrationError(
        f"jaw_calibration={calibration!r} is neither a JawCalibration, its dict, "
        "nor a function of counts."
    )


def _from_session(session: Any, key: str) -> Any:
    """A calibration stored with a recording (``None`` if it has none)."""
    calibration = getattr(session, "calibration", None)
    if not callable(calibration):
        return None
    try:
        return calibration(key)
    except KeyError:
        return None


def _truth_targets(session: Any, aligned: AlignedSession) -> NDArray[np.float64] | None:
    """Noise-free targets of a simulated session, as the pipeline sees them.

    The truth is read densely where the glove's samples land (true instant
    plus the board's mean latency, the clock the grid is on), then put
    through the same resampling and anti-alias low-pass as the measured
    targets, so that ``y - y_true`` is the measurement error alone.
    """
    truth = getattr(session, "truth", None)
    if truth is None or not hasattr(truth, "evaluate") or not len(aligned):
        return None

    latency_ns = round(truth.clocks["board"].latency_s * 1e9)
    rate = 4.0 * aligned.rate
    t0 = (aligned.t_ns[0] - truth.host_t0_ns - latency_ns) / 1e9 - 0.2
    t1 = (aligned.t_ns[-1] - truth.host_t0_ns - latency_ns) / 1e9 + 0.2
    t = np.arange(t0, t1, 1.0 / rate)
    ev = truth.evaluate(t)
    host = truth.host_t0_ns + latency_ns + np.round(t * 1e9).astype(np.int64)
    lowpass = aligned.meta.get("lowpass_hz", {})
    rel, mask = resample_orientation(
        host,
        ev["relative_quaternion"],
        aligned.t_ns,
        period_ns=1e9 / rate,
        lowpass_hz=lowpass.get("polaris"),
    )
    jaw, jmask = resample_linear(
        host,
        ev["jaw"],
        aligned.t_ns,
        period_ns=1e9 / rate,
        lowpass_hz=lowpass.get("hx711"),
    )
    out = np.full((len(aligned), 4), np.nan)
    ok = mask & jmask
    out[ok, :3] = qto_euler(rel[ok], TOOL_EULER_SEQ)
    out[ok, 3] = jaw[ok]
    return out


def to_dataset(
    aligned: AlignedSession,
    *,
    jaw_calibration: Any = None,
    representation: str = "quaternions",
    static_pose: Any = None,
    joint_angles_options: Mapping[str, Any] | None = None,
    tool: str = "tool",
    wrist_tool: str = "wrist",
    y_true: NDArray[np.float64] | None = None,
    skip_s: float = 0.0,
) -> Dataset:
    """The rows of one aligned session as a :class:`~handtool.dataset.Dataset`.

    Parameters
    ----------
    aligned : AlignedSession
    jaw_calibration : JawCalibration, dict or callable
        HX711 counts to jaw degrees.
    representation : {"quaternions", "angles"}, default="quaternions"
        X as the 48 raw IMU quaternion columns (w, x, y, z per sensor,
        canonical sign; for ``JointAngles`` in the Pipeline) or as the 15
        joint angles (degrees).
    static_pose : StaticPose, its dict or array of shape (48,), optional
        The session's static-pose reference of
        :class:`~handtool.preprocessing.JointAngles`, its sensors matched to
        the session's hand model by name (an array is taken to be in the
        model's order): applied for
        ``"angles"``; for ``"quaternions"``, kept in ``meta["static_poses"]``
        under the session's name, for the joint angles at training.
    joint_angles_options : mapping, optional
        More ``JointAngles`` parameters (``offset="heading"`` for BNO055 IMU
        mode).
    tool, wrist_tool : str
        The Polaris tools: y is the pose of ``tool`` relative to
        ``wrist_tool``, ``inv(P_W) * P_T``, as roll/pitch/yaw in
        :data:`~handtool.dataset.TOOL_EULER_SEQ`.
    y_true : ndarray of shape (m, 4), optional
        Noise-free targets on the grid (simulated sessions).
    skip_s : float, default=0.0
        Drop the first seconds (a static pose, the pick-up).

    Returns
    -------
    dataset : Dataset
        One group; invalid rows are dropped and counted in
        ``meta["dropped"]`` (by reason; a row may have several) and
        ``meta["n_dropped"]``.
    """

    if representation not in REPRESENTATIONS:
        raise ValueError(
            f"representation={representation!r} is not one of {REPRESENTATIONS!r}."
        )
    for name in (tool, wrist_tool):
        if name not in aligned.tools:
            raise AlignmentError(
                f"the session has no Polaris tool {name!r}; tools: {sorted(aligned.tools)!r}."
            )
    hm = aligned.hand_model
    m = len(aligned)
    W, T = aligned.tools[wrist_tool], aligned.tools[tool]
    reasons: dict[str, NDArray[np.bool_]] = {
        "imu": ~aligned.imu_mask.all(axis=1),
        "wrist": ~W["mask"],
        "tool": ~T["mask"],
    }
    if aligned.hx711_counts is None:
        raise AlignmentError(
            f"session {aligned.name!r} has no HX711 stream: the jaw target needs it."
        )
    reasons["hx711"] = ~aligned.hx711_mask
    t = aligned.t
    if skip_s > 0:
        reasons["skipped"] = t < skip_s
    if y_true is not None:
        reasons["truth"] = ~np.isfinite(y_true).all(axis=1)
    bad = np.zeros(m, dtype=bool)
    for r in reasons.values():
        bad |= r
    keep = ~bad

    jaw = _jaw_function(jaw_calibration, f"session {aligned.name!r}")
    rel = qmul(qconj(W["quaternion"][keep]), T["quaternion"][keep])
    angles = qto_euler(rel, TOOL_EULER_SEQ)
    y = np.column_stack(
        [angles, np.asarray(jaw(aligned.hx711_counts[keep]), dtype=np.float64)]
    )
    q = qcanonical(aligned.imu_quaternion[keep]).reshape(
        int(keep.sum()), 4 * hm.n_sensors
    )
    poses: dict[str, Any] = {}
    if representation == "quaternions":
        X, names = q, hm.quaternion_feature_names
        reference = static_pose_reference(static_pose, hm)
        if reference is not None:
            poses[aligned.name] = reference.tolist()
    else:
        from ..preprocessing import JointAngles

        ja = JointAngles(
            hand_model=hm,
            static_pose=static_pose_reference(static_pose, hm),
            **dict(joint_angles_options or {}),
        )
        X = ja.fit_transform(q) if len(q) else np.empty((0, hm.n_joints))
        names = hm.joint_names
    lag = aligned.lag
    meta: dict[str, Any] = {
        "source": "handtool.alignment.build_dataset",
        "rate": aligned.rate,
        "representation": representation,
        "tool_euler_seq": TOOL_EULER_SEQ,
        "hand_model": hm.name,
        "session_names": [aligned.name],
        "n_grid": m,
        "n_dropped": int(bad.sum()),
        "dropped": {k: int(v.sum()) for k, v in reasons.items()},
        "lag_ms": None if lag is None else lag.lag_s * 1e3,
        "lag_stderr_ms": None if lag is None else lag.stderr_s * 1e3,
        "lag_confident": None if lag is None else bool(lag.confident),
        "lag_applied_ms": aligned.lag_applied_s * 1e3,
        "clocks": summarize(aligned.clocks),
        "rows": {"host_ns": aligned.t_ns[keep]},
    }
    if poses:
        meta["static_poses"] = poses
    if len(y) >= 2:
        check_data(
            None,
            y,
            target_names=TARGET_NAMES,
            session_names=[aligned.name or "(unnamed)"],
            what="aligned rows",
        )
    return Dataset(
        X=X,
        y=y,
        groups=np.zeros(len(X), dtype=np.int64),
        t=t[keep],
        feature_names=names,
        target_names=TARGET_NAMES,
        y_true=None if y_true is None else y_true[keep],
        meta=meta,
    )


def _load(session: Any) -> Any:
    if isinstance(session, str | Path):
        from ..recording import read_session

        return read_session(session)
    return session


def build_dataset(
    sessions: Any,
    *,
    representation: str = "quaternions",
    jaw_calibration: Any = None,
    static_pose: Any = None,
    names: Sequence[str] | None = None,
    rate: float = 30.0,
    skip_s: float = 0.0,
    joint_angles_options: Mapping[str, Any] | None = None,
    tool: str = "tool",
    on_session: Callable[[Any, AlignedSession], None] | None = None,
    **align_options: Any,
) -> Dataset:
    """Align one or several sessions and stack their rows into one Dataset.

    The same :class:`~handtool.dataset.Dataset` as
    :func:`~handtool.datasets.make_hand_tool_dataset` gives: ``X`` (48 raw
    quaternion columns or 15 joint angles), ``y`` (the tool's roll, pitch,
    yaw relative to the wrist marker, ``inv(P_W) * P_T``, in
    :data:`~handtool.dataset.TOOL_EULER_SEQ`, and the jaw from the
    calibrated gauge, degrees), ``groups`` (one per session), ``t`` (s since
    the session's first grid point). Rows where any input or target was
    masked (occlusion, sensor dropout, a gap) are dropped and counted, never
    filled in.

    Parameters
    ----------
    sessions : session or sequence of sessions
        Each a :class:`~handtool.recording.Recording`, a path to a session
        file, a simulated session, a mapping of streams, or an
        :class:`AlignedSession`.
    representation : {"quaternions", "angles"}, default="quaternions"
    jaw_calibration : JawCalibration, dict, callable or sequence of them, optional
        One for all sessions or one per session; by default each
        recording's own (``calibrations={"jaw": ...}`` when recording).
    static_pose : StaticPose, dict, array or list of them, optional
        Applied for ``"angles"``, kept by session name in
        ``meta["static_poses"]`` for ``"quaternions"`` (see
        :func:`to_dataset`); by default each recording's own, if any. A list (or
        tuple) of poses gives one per session; a single pose or array (also
        an (n_frames, 48) array, averaged) serves every session.
    names : sequence of str, optional
        Session names (the recording file names otherwise).
    rate : float, default=30.0
        Grid rate, Hz.
    skip_s : float, default=0.0
        Drop the first seconds of every session.
    joint_angles_options : mapping, optional
        See :func:`to_dataset`.
    tool : str, default="tool"
        The Polaris tool whose pose relative to ``wrist_tool`` is the target.
    on_session : callable, optional
        ``on_session(session, aligned)`` after each session is read and
        aligned, before its rows are built: the loaded session (e.g. the
        :class:`~handtool.recording.Recording`) and its
        :class:`AlignedSession`, for progress or status lines.
    **align_options
        Passed to :func:`align_session` (``lag``, ``max_gap``...).

    Returns
    -------
    dataset : Dataset
        ``meta["parts"]`` holds each session's alignment report (lag,
        clocks, dropped rows by reason). For simulated sessions ``y_true``
        holds the noise-free targets seen through the same grid and
        anti-alias low-pass as ``y`` (pass ``lowpass_hz=None`` to compare
        with instantaneous values).

    Examples
    --------
    >>> from handtool.datasets import simulate_session
    >>> from handtool.calibration import fit_jaw_calibration
    >>> sims = [simulate_session(duration_s=30.0, random_state=k) for k in (0, 1)]
    >>> jaws = [fit_jaw_calibration(s.truth.jaw_gauge.counts([0, 10, 20, 30]),
    ...                             [0, 10, 20, 30]) for s in sims]
    >>> ds = build_dataset(sims, jaw_calibration=jaws, names=["s0", "s1"])
    >>> ds.X.shape[1], ds.target_names, ds.session_names
    (48, ('roll', 'pitch', 'yaw', 'jaw'), ('s0', 's1'))
    >>> bool(np.all(ds.meta["n_dropped"] >= 0)), ds.y_true is not None
    (True, True)
    """

    single = isinstance(sessions, str | Path | Mapping | AlignedSession)
    if single or hasattr(sessions, "streams"):
        sessions = [sessions]
    sessions = list(sessions)
    if not sessions:
        raise ValueError("sessions is empty; give at least one session.")
    k = len(sessions)

    def per_session(value: Any, what: str) -> list[Any]:
        if not isinstance(value, list | tuple):
            return [value] * k
        # A list of numbers is one (48,) pose; a list of anything else (poses,
        # dicts, arrays) has one entry per session. An array is one pose for all.
        if what == "static_pose" and all(isinstance(v, Real) for v in value):
            return [value] * k
        if len(value) != k:
            raise ValueError(f"{what} has {len(value)} entries for {k} sessions.")
        return list(value)

    jaws = per_session(jaw_calibration, "jaw_calibration")
    poses = per_session(static_pose, "static_pose")
    if names is not None and len(names) != k:
        raise ValueError(f"names has {len(names)} entries for {k} sessions.")
    parts = []
    seen: set[str] = set()
    for i, raw in enumerate(sessions):
        session = _load(raw)
        jaw = jaws[i] if jaws[i] is not None else _from_session(session, "jaw")
        where = (
            f"session {i} ({getattr(session, 'path', None) or type(session).__name__})"
        )
        _jaw_function(jaw, where)  # fail before the work, not after
        if isinstance(session, AlignedSession):
            aligned = dataclasses.replace(session)  # renamed below, not the caller's
        else:
            name = None if names is None else names[i]
            aligned = align_session(session, rate=rate, name=name, **align_options)
        if names is not None:
            aligned.name = names[i]
        elif aligned.name in seen:
            # Sessions are told apart by name; two unnamed ones must not merge.
            aligned.name = f"{aligned.name}-{i}"
        seen.add(aligned.name)
        if on_session is not None:
            on_session(session, aligned)
        pose = (
            poses[i] if poses[i] is not None else _from_session(session, "static_pose")
        )
        parts.append(
            to_dataset(
                aligned,
                jaw_calibration=jaw,
                representation=representation,
                static_pose=pose,
                joint_angles_options=joint_angles_options,
                y_true=_truth_targets(session, aligned),
                skip_s=skip_s,
                tool=tool,
                wrist_tool=align_options.get("wrist_tool", "wrist"),
            )
        )
    if len(parts) == 1:
        return parts[0]
    ds = Dataset.concatenate(parts)
    ds.meta["n_dropped"] = int(sum(p.meta["n_dropped"] for p in parts))
    return ds
