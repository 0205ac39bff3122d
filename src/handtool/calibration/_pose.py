"""The glove's static pose: each sensor's mean orientation, for JointAngles."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from ..exceptions import CalibrationError
from ..hand import HandModel, default_hand_model
from ._files import _FILE_VERSION, _POSE_KIND, _check_kind, _load, _now, _save

__all__ = ["StaticPose", "fit_static_pose", "static_pose_reference"]


@dataclass(frozen=True, eq=False)
class StaticPose:
    """Each sensor's mean orientation in the static pose.

    Parameters
    ----------
    quaternions : ndarray of shape (n_sensors, 4)
        Mean unit quaternions, **(w, x, y, z) scalar first**, w >= 0.
    sensor_names : tuple of str
        Sensor order (the hand model's).
    n_frames : tuple of int
        Valid frames averaged for each sensor.
    spread_deg : tuple of float
        95th percentile of each sensor's angle from its mean during the
        capture: how still the hand was.
    created : str, default=""
        ISO 8601 UTC time of the capture (metadata).
    meta : dict, default={}

    Examples
    --------
    >>> import numpy as np
    >>> q = np.tile([1.0, 0.0, 0.0, 0.0], (50, 12, 1))
    >>> pose = fit_static_pose(q)
    >>> pose.reference.shape, pose.reference[:4].tolist()
    ((48,), [1.0, 0.0, 0.0, 0.0])
    """

    quaternions: NDArray[np.float64]
    sensor_names: tuple[str, ...]
    n_frames: tuple[int, ...] = ()
    spread_deg: tuple[float, ...] = ()
    created: str = ""
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        q = np.asarray(self.quaternions, dtype=np.float64)
        names = tuple(self.sensor_names)
        if q.ndim != 2 or q.shape != (len(names), 4):
            raise CalibrationError(
                f"quaternions must have shape (n_sensors, 4) = ({len(names)}, 4) for "
                f"sensors {names!r}, got {q.shape!r}."
            )
        norm = np.linalg.norm(q, axis=1)
        if not (np.isfinite(q).all() and np.all(np.abs(norm - 1) < 1e-6)):
            raise CalibrationError(
                "static pose quaternions must be finite unit (w, x, y, z)."
            )
        q = q.copy()
        q.flags.writeable = False
        object.__setattr__(self, "quaternions", q)
        object.__setattr__(self, "sensor_names", names)

    @property
    def reference(self) -> NDArray[np.float64]:
        """The (4 * n_sensors,) row of w-first quaternions for ``JointAngles``."""
        return self.quaternions.reshape(-1).copy()

    def for_model(self, hand_model: HandModel | None = None) -> NDArray[np.float64]:
        """:attr:`reference` in ``hand_model``'s sensor order (checked by name)."""
        model = hand_model or default_hand_model()
        missing = [s for s in model.sensor_names if s not in self.sensor_names]
        if missing:
            raise CalibrationError(
                f"the static pose has no sensors {missing!r} of hand model "
                f"{model.name!r}; it was captured for {list(self.sensor_names)!r}."
            )
        idx = [self.sensor_names.index(s) for s in model.sensor_names]
        return self.quaternions[idx].reshape(-1).copy()

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (see :meth:`save`)."""
        return {
            "kind": _POSE_KIND,
            "version": _FILE_VERSION,
            "quaternion_order": "wxyz",
            "sensor_names": list(self.sensor_names),
            "quaternions": self.quaternions.tolist(),
            "n_frames": list(map(int, self.n_frames)),
            "spread_deg": list(map(float, self.spread_deg)),
            "created": self.created,
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> StaticPose:
        """Rebuild from :meth:`to_dict` output; CalibrationError if malformed."""
        _check_kind(data, _POSE_KIND)
        if data.get("quaternion_order", "wxyz") != "wxyz":
            raise CalibrationError(
                f"quaternion_order={data['quaternion_order']!r}; handtool writes 'wxyz'."
            )
        try:
            return cls(
                quaternions=np.asarray(data["quaternions"], dtype=np.float64),
                sensor_names=tuple(str(s) for s in data["sensor_names"]),
                n_frames=tuple(int(n) for n in data.get("n_frames", ())),
                spread_deg=tuple(float(s) for s in data.get("spread_deg", ())),
                created=str(data.get("created", "")),
                meta=dict(data.get("meta", {})),
            )
        except (KeyError, TypeError, ValueError) as err:
            if isinstance(err, CalibrationError):
                raise
            raise CalibrationError(f"malformed static pose: {err!r}") from err

    def save(self, path: str | Path) -> Path:
        """Write the pose as JSON; returns the path."""
        return _save(self.to_dict(), path)

    @classmethod
    def load(cls, path: str | Path) -> StaticPose:
        """Read a pose written by :meth:`save`; CalibrationError if damaged."""
        return _load(cls.from_dict, path)


def fit_static_pose(
    quaternions: ArrayLike,
    valid: ArrayLike | None = None,
    *,
    sensor_names: Sequence[str] | None = None,
    min_frames: int = 10,
    max_spread_deg: float = 5.0,
    meta: dict[str, Any] | None = None,
) -> StaticPose:
    """Average each sensor's orientation over a static-pose capture.

    Parameters
    ----------
    quaternions : array-like of shape (n_frames, n_sensors, 4) or (n_frames, 4 * n_sensors)
        Captured quaternions, **(w, x, y, z) scalar first**, not necessarily
        normalised; NaN rows are ignored like invalid ones.
    valid : array-like of bool, shape (n_frames, n_sensors), optional
        Which samples the board read (``BoardFrame.valid``); default all.
    sensor_names : sequence of str, optional
        Default: the default hand model's sensors.
    min_frames : int, default=10
        Fewest valid frames accepted per sensor.
    max_spread_deg : float, default=5.0
        Largest accepted 95th percentile angle of a sensor from its mean.
    meta : dict, optional

    Returns
    -------
    StaticPose

    Raises
    ------
    CalibrationError
        Wrong shape, a sensor with too few valid frames (not connected?), or
        one that moved more than ``max_spread_deg`` during the capture.

    Examples
    --------
    Two sensors, 30 frames of a 1-degree tremor about a fixed pose; the
    sensors send ``q`` or ``-q`` at random, which a rotation mean ignores:

    >>> import numpy as np
    >>> from scipy.spatial.transform import Rotation
    >>> rng = np.random.default_rng(0)
    >>> true = Rotation.from_euler("xyz", [[10, 0, 0], [0, 45, 0]], degrees=True)
    >>> tremor = Rotation.from_rotvec(rng.normal(0, 0.01, (60, 3)))
    >>> q = (Rotation.concatenate([true] * 30) * tremor).as_quat(scalar_first=True)
    >>> q *= rng.choice([-1.0, 1.0], (60, 1))
    >>> pose = fit_static_pose(q.reshape(30, 2, 4), sensor_names=["a", "b"])
    >>> err = Rotation.from_quat(pose.quaternions, scalar_first=True).inv() * true
    >>> bool(np.degrees(err.magnitude()).max() < 0.5), pose.n_frames
    (True, (30, 30))
    """
    names = tuple(sensor_names or default_hand_model().sensor_names)
    q = np.asarray(quaternions, dtype=np.float64)
    if q.ndim == 2 and q.shape[1] == 4 * len(names):
        q = q.reshape(q.shape[0], len(names), 4)
    if q.ndim != 3 or q.shape[1:] != (len(names), 4):
        raise CalibrationError(
            f"quaternions must have shape (n_frames, {len(names)}, 4) or "
            f"(n_frames, {4 * len(names)}), got {q.shape!r}."
        )
    ok = np.isfinite(q).all(axis=2) & (np.linalg.norm(np.nan_to_num(q), axis=2) > 0.5)
    if valid is not None:
        v = np.asarray(valid, dtype=bool)
        if v.shape != ok.shape:
            raise CalibrationError(
                f"valid must have shape {ok.shape!r}, got {v.shape!r}."
            )
        ok &= v
    means, counts, spreads = [], [], []
    for i, name in enumerate(names):
        rows = q[ok[:, i], i]
        if len(rows) < min_frames:
            raise CalibrationError(
                f"sensor {name!r} has {len(rows)} valid frames of {len(q)}, fewer "
                f"than the {min_frames} needed; is it connected and reading?"
            )
        rot = Rotation.from_quat(
            rows / np.linalg.norm(rows, axis=1, keepdims=True), scalar_first=True
        )
        mean = rot.mean()
        spread = float(np.percentile(np.degrees((mean.inv() * rot).magnitude()), 95))
        if spread > max_spread_deg:
            raise CalibrationError(
                f"sensor {name!r} moved {spread:.1f} deg (95th percentile) during the "
                f"capture, more than the {max_spread_deg:g} deg allowed. Hold the hand "
                "still (flat, fingers extended and together, wrist neutral) and "
                "capture again."
            )
        means.append(mean.as_quat(canonical=True, scalar_first=True))
        counts.append(len(rows))
        spreads.append(spread)
    return StaticPose(
        quaternions=np.array(means),
        sensor_names=names,
        n_frames=tuple(counts),
        spread_deg=tuple(spreads),
        created=_now(),
        meta=dict(meta or {}),
    )


def static_pose_reference(
    static_pose: Any, hand_model: HandModel | None = None
) -> NDArray[np.float64] | None:
    """A static pose in any form handtool takes, as the ``4 * n_sensors`` reference.

    The one converter behind every ``static_pose=`` argument (the alignment,
    the glove stepper, the recorder's skeleton): a :class:`StaticPose`, or
    its dict (:meth:`StaticPose.to_dict`, or any mapping with
    ``sensor_names`` and ``quaternions``), is put in ``hand_model``'s sensor
    order by name; an object with a ``reference``, or a bare array, is taken
    to be in that order already.

    Parameters
    ----------
    static_pose : StaticPose, mapping, array-like of shape (4 * n_sensors,) or None
    hand_model : HandModel or None, default=None
        The glove's model (:func:`~handtool.hand.default_hand_model`).

    Returns
    -------
    reference : ndarray of shape (4 * n_sensors,) or None
        (w, x, y, z) per sensor, in the model's order; ``None`` for ``None``.

    Raises
    ------
    CalibrationError
        A mapping that is not a static pose, or a pose without a sensor of
        the model.

    Examples
    --------
    >>> pose = StaticPose(quaternions=[[1.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0]],
    ...                   sensor_names=("hand", "forearm"))
    >>> from handtool.hand import HandModel, Joint, Sensor
    >>> model = HandModel(
    ...     sensors=[Sensor("forearm"), Sensor("hand", parent="forearm")],
    ...     joints=[Joint("wr_j1", "forearm", "hand", 0)],
    ... )
    >>> static_pose_reference(pose.to_dict(), model).tolist()
    [0.0, 1.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]
    """
    if static_pose is None:
        return None
    if isinstance(static_pose, Mapping):
        if "kind" not in static_pose and "sensor_names" in static_pose:
            static_pose = StaticPose(
                quaternions=np.asarray(static_pose["quaternions"], dtype=np.float64),
                sensor_names=tuple(str(s) for s in static_pose["sensor_names"]),
            )
        else:
            static_pose = StaticPose.from_dict(dict(static_pose))
    for_model = getattr(static_pose, "for_model", None)
    if callable(for_model):
        return np.asarray(for_model(hand_model), dtype=np.float64)
    return np.asarray(getattr(static_pose, "reference", static_pose), np.float64)
