"""JointAngles: 12 IMU quaternions -> 15 anatomical joint angles."""

from __future__ import annotations

from numbers import Real
from pathlib import Path

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin, _fit_context
from sklearn.utils._param_validation import Interval, StrOptions
from sklearn.utils.validation import (
    check_array,
    check_is_fitted,
    validate_data,
)

from .._quaternion import euler_plan, is_tait_bryan, qcanonical, qconj, qmean, qmul
from .._stepper import Stateless
from ..hand import HandModel, default_hand_model
from ..rotations import check_quaternions
from ._base import StepperTransformerMixin, input_feature_names
from ._validation import check_quaternion_blocks

__all__ = ["JointAngles"]


class JointAngles(StepperTransformerMixin, TransformerMixin, BaseEstimator):
    """Joint angles in degrees from the glove's IMU quaternions.

    Each joint reads the rotation of a child segment in its parent's frame,
    ``R_rel = inv(R_parent) * R_child``, decomposed by the hand model's Euler
    sequence (flexion first). An optional static-pose calibration makes every
    joint read zero in a reference pose (hand flat, fingers extended and
    together, wrist neutral), absorbing how each IMU sits on its segment.

    Parameters
    ----------
    hand_model : HandModel, str or path, default=None
        The glove's model, or a TOML/JSON file describing it. ``None`` is
        :func:`handtool.hand.default_hand_model` (12 IMUs, 15 joints).
    static_pose : array-like of shape (4 * n_sensors,) or (n_frames, 4 * n_sensors), default=None
        Quaternions (w, x, y, z per sensor, in the model's sensor order)
        captured in the static pose; several frames are averaged per sensor
        with :meth:`scipy.spatial.transform.Rotation.mean`. ``None`` assumes
        every IMU is aligned with its segment.
    offset : {"mounting", "heading"}, default="mounting"
        What the static pose corrects. ``"mounting"``: each sensor sits
        rotated on its segment (a fixed rotation on the right, ``R * S``);
        right for NDOF fusion. ``"heading"``: each sensor has its own world
        reference (a fixed rotation on the left, ``C * R``); right for
        BNO055 IMU mode, whose yaw reference is arbitrary at power-up.
    norm_tolerance : float, default=0.05
        Largest accepted ``|norm - 1|`` of an input quaternion; raw sensor
        quaternions are close to, not exactly, unit length.

    Attributes
    ----------
    hand_model_ : HandModel
        The model used.
    corrections_ : ndarray of shape (n_sensors, 4)
        Per-sensor calibration quaternions (identity without a static pose).
    n_features_in_ : int
        ``4 * n_sensors``.
    feature_names_in_ : ndarray of str
        Input column names, when X had them.

    See Also
    --------
    QuaternionToEuler : Euler angles of each quaternion, no joints.

    Examples
    --------
    >>> import numpy as np
    >>> from handtool.hand import default_hand_model
    >>> model = default_hand_model()
    >>> angles = np.zeros((2, 15))
    >>> angles[:, model.joint_names.index("ff_j2")] = [10.0, 45.0]
    >>> X = model.segment_quaternions(angles).reshape(2, 48)
    >>> ja = JointAngles().fit(X)
    >>> ja.transform(X)[:, 1].round(6)
    array([10., 45.])
    >>> ja.get_feature_names_out()[:3]
    array(['ff_j1', 'ff_j2', 'ff_j3'], dtype=object)
    """

    _parameter_constraints: dict = {
        "hand_model": [HandModel, str, Path, None],
        "static_pose": ["array-like", None],
        "offset": [StrOptions({"mounting", "heading"})],
        "norm_tolerance": [Interval(Real, 0, None, closed="left")],
    }

    def __init__(
        self,
        *,
        hand_model=None,
        static_pose=None,
        offset="mounting",
        norm_tolerance=0.05,
    ):
        self.hand_model = hand_model
        self.static_pose = static_pose
        self.offset = offset
        self.norm_tolerance = norm_tolerance

    def _resolve_model(self) -> HandModel:
        if self.hand_model is None:
            return default_hand_model()
        if isinstance(self.hand_model, HandModel):
            return self.hand_model
        return HandModel.load(self.hand_model)

    @_fit_context(prefer_skip_nested_validation=True)
    def fit(self, X, y=None):
        """Check X against the hand model and compute the calibration.

        Parameters
        ----------
        X : array-like of shape (n_samples, 4 * n_sensors)
            Quaternions (w, x, y, z) of every sensor, in sensor order.
        y : None
            Ignored.

        Returns
        -------
        self : JointAngles
        """
        model = self._resolve_model()
        # Everything is checked before any fitted attribute changes, so a failed
        # refit leaves the previous fit intact rather than half replaced.
        checked = check_array(X, dtype=np.float64)
        width = 4 * model.n_sensors
        if checked.shape[1] != width:
            raise ValueError(
                f"X has {checked.shape[1]} columns, but hand model {model.name!r} has "
                f"{model.n_sensors} sensors and needs {width} (w, x, y, z per sensor)."
            )
        check_quaternion_blocks(
            checked, block_names=model.sensor_names, norm_tolerance=self.norm_tolerance
        )
        corrections = self._corrections(model)
        validate_data(self, X, dtype=np.float64, reset=True)
        self.corrections_ = corrections
        self.hand_model_ = model
        return self

    def _corrections(self, model: HandModel) -> np.ndarray:
        n = model.n_sensors
        identity = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1))
        if self.static_pose is None:
            return identity
        pose = np.asarray(self.static_pose, dtype=np.float64)
        if pose.ndim == 1:
            pose = pose[None, :]
        if pose.ndim != 2 or pose.shape[1] != 4 * n or pose.shape[0] == 0:
            raise ValueError(
                f"static_pose must have shape ({4 * n},) or (n_frames, {4 * n}) for "
                f"{n} sensors, got {np.shape(self.static_pose)!r}."
            )
        q = check_quaternions(
            pose.reshape(-1, n, 4),
            norm_tolerance=self.norm_tolerance,
            name="static_pose",
        )
        ref = np.array([qmean(q[:, i]) for i in range(n)])
        axes = ref[model.sensor_index(model.axes_sensor)]
        if self.offset == "mounting":
            return qcanonical(qmul(qconj(ref), axes))  # R_i * S_i == axes at rest
        return qcanonical(qmul(axes, qconj(ref)))  # C_i * R_i == axes at rest

    def _calibrated(self, q: np.ndarray) -> np.ndarray:
        corr = self.corrections_[None, :, :]
        if self.offset == "mounting":
            return qmul(q, corr)
        return qmul(corr, q)

    def transform(self, X):
        """Joint angles of each row.

        Parameters
        ----------
        X : array-like of shape (n_samples, 4 * n_sensors)
            Quaternions (w, x, y, z) of every sensor, in sensor order. ``q``
            and ``-q`` give the same angles.

        Returns
        -------
        angles : ndarray of shape (n_samples, n_joints)
            Degrees, in the hand model's joint order.
        """
        check_is_fitted(self)
        X = validate_data(self, X, dtype=np.float64, reset=False)
        model = self.hand_model_
        q = check_quaternion_blocks(
            X, block_names=model.sensor_names, norm_tolerance=self.norm_tolerance
        )
        return model.joint_angles(self._calibrated(q))

    def get_feature_names_out(self, input_features=None):
        """Joint names, in output order.

        Parameters
        ----------
        input_features : array-like of str or None, default=None
            Ignored beyond a consistency check with ``feature_names_in_``.

        Returns
        -------
        feature_names_out : ndarray of str objects
        """
        check_is_fitted(self)
        input_feature_names(self, input_features)
        return np.asarray(self.hand_model_.joint_names, dtype=object)


class _JointAnglesStepper(Stateless):
    """Single-row JointAngles with a handful of numpy calls; same numbers as ``transform``."""

    def __init__(self, fitted: JointAngles):
        model = fitted.hand_model_
        self.n_in = 4 * model.n_sensors
        self.n_out = model.n_joints
        self._model = model
        # A joint's rotation conj(q_p c_p) * (q_c c_c) (or with the calibration on
        # the left) is bilinear in the two raw sensor quaternions, and rotation-
        # matrix entries are quadratic: the step is a few small matrix products
        # against constants, and only the entry arcsin needs is normalised
        # (atan2 ignores scale).
        self._out = np.empty(model.n_joints)
        self._groups = []
        mounting = fitted.offset == "mounting"
        corr = fitted.corrections_
        eye = np.eye(4)
        for group in model.kinematic_plan.groups:
            seq, parents, children, cols = (
                group.seq,
                group.parents,
                group.children,
                group.columns,
            )
            if not is_tait_bryan(seq):
                self._groups = None
                break
            bilinear = np.empty(
                (len(parents), 4, 4, 4)
            )  # [edge, k (parent), i (out), j (child)]
            for e, (p, c) in enumerate(zip(parents, children, strict=True)):
                for k in range(4):
                    for j in range(4):
                        if mounting:
                            qp, qc = (
                                qmul(eye[k], corr[p]),
                                qmul(eye[j], corr[c]),
                            )
                        else:
                            qp, qc = (
                                qmul(corr[p], eye[k]),
                                qmul(corr[c], eye[j]),
                            )
                        bilinear[e, k, :, j] = qmul(qconj(qp), qc)
            m, columns = euler_plan(seq)
            src, dst = [], []
            for e, edge_cols in enumerate(cols):
                for k, col in enumerate(edge_cols):
                    if col >= 0:
                        src.append(3 * e + columns[k])
                        dst.append(col)
            buf = np.empty((len(parents), 3))
            self._groups.append(
                (
                    parents,
                    children,
                    bilinear.reshape(len(parents), 4, 16),
                    m,
                    buf,
                    np.array(src),
                    np.array(dst),
                )
            )
        self._corrections = corr
        self._mounting = mounting
        # |q|^2 within (1 +- tol)^2 of 1 <=> |q| within tol of 1
        self._norm2_tolerance = (1.0 + fitted.norm_tolerance) ** 2 - 1.0

    def step(self, row: np.ndarray) -> np.ndarray:
        q = row.reshape(-1, 4)
        # transform() refuses a zero or clearly non-unit quaternion; the step
        # answers NaN instead, which a control loop treats as sensor loss.
        norms2 = np.einsum("ki,ki->k", q, q)
        if np.any(np.abs(norms2 - 1.0) > self._norm2_tolerance):
            self._out[:] = np.nan
            return self._out
        if self._groups is None:
            q = q / np.sqrt(np.einsum("ki,ki->k", q, q))[:, None]
            c = self._corrections
            q = qmul(q, c) if self._mounting else qmul(c, q)
            self._out[:] = self._model.joint_angles(q[None])[0]
            return self._out
        for parents, children, bilinear, m, buf, src, dst in self._groups:
            n = len(parents)
            rel = (
                (q[parents, None, :] @ bilinear).reshape(n, 4, 4) @ q[children, :, None]
            )[:, :, 0]
            e = ((rel @ m).reshape(n, 5, 4) * rel[:, None, :]).sum(-1)
            np.arctan2(e[:, :2], e[:, 2:4], out=buf[:, :2])
            middle = e[:, 4] / np.einsum("ki,ki->k", rel, rel)
            np.arcsin(np.minimum(np.maximum(middle, -1.0), 1.0), out=buf[:, 2])
            self._out[dst] = buf.ravel()[src]
        self._out *= _DEGREES
        return self._out


_DEGREES = 180.0 / np.pi


JointAngles._stepper_class = _JointAnglesStepper
