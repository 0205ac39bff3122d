"""JointAngles: 12 IMU quaternions -> 15 anatomical joint angles."""

from __future__ import annotations

from numbers import Real
from pathlib import Path

import numpy as np
from sklearn.base import BaseEstimator, TransformerMixin, _fit_context
from sklearn.utils.validation import (
    check_array,
    check_is_fitted,
    validate_data,
)

from .._checks import Interval, StrOptions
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
        return _JointAngleKernel(self)(q)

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


class _JointAngleKernel:
    """Joint angles (degrees) of raw sensor quaternions: ``transform`` and the stepper.

    A joint's rotation ``conj(q_p c_p) * (q_c c_c)`` (or with the calibration
    on the left) is bilinear in the two raw sensor quaternions, and
    rotation-matrix entries are quadratic in it: the angles are a few small
    matrix products against constants made once from the fitted
    calibration, and only the entry arcsin needs is normalised (atan2
    ignores scale), so the quaternions may have any norm. A hand model
    with a joint sequence that is not Tait-Bryan takes the hand model's
    own kinematics instead.
    """

    def __init__(self, fitted: JointAngles) -> None:
        model = fitted.hand_model_
        self.n_joints = model.n_joints
        self._model = model
        self._corrections = fitted.corrections_
        self._mounting = fitted.offset == "mounting"
        self._groups: list[tuple[np.ndarray, ...]] | None = []
        eye = np.eye(4)
        for group in model.kinematic_plan.groups:
            if not is_tait_bryan(group.seq):
                self._groups = None
                break
            parents, children = group.parents, group.children
            cp = self._corrections[parents][:, None, :]
            cc = self._corrections[children][:, None, :]
            # [edge, k, :] the parent's calibrated quaternion for q_p = e_k,
            # [edge, j, :] the child's for q_c = e_j
            qp = qmul(eye, cp) if self._mounting else qmul(cp, eye)
            qc = qmul(eye, cc) if self._mounting else qmul(cc, eye)
            full = qmul(qconj(qp)[:, :, None, :], qc[:, None, :, :])  # [e, k, j, i]
            bilinear = full.transpose(0, 1, 3, 2).reshape(len(parents), 4, 16)
            m, columns = euler_plan(group.seq)
            src, dst = [], []
            for e, edge_cols in enumerate(group.columns):
                for k, col in enumerate(edge_cols):
                    if col >= 0:
                        src.append(3 * e + columns[k])
                        dst.append(col)
            self._groups.append(
                (parents, children, bilinear, m, np.array(src), np.array(dst))
            )

    def __call__(self, q: np.ndarray, out: np.ndarray | None = None) -> np.ndarray:
        """Angles (n, n_joints) of quaternions (n, n_sensors, 4), into ``out`` if given."""
        n = q.shape[0]
        if out is None:
            out = np.empty((n, self.n_joints))
        if self._groups is None:
            c = self._corrections[None]
            out[:] = self._model.joint_angles(
                qmul(q, c) if self._mounting else qmul(c, q)
            )
            return out
        for parents, children, bilinear, m, src, dst in self._groups:
            k = len(parents)
            # edge-major, so each product is one matrix product per edge
            qp = q[:, parents].transpose(1, 0, 2)  # (k, n, 4)
            qc = q[:, children].transpose(1, 0, 2)
            forms = (qp @ bilinear).reshape(k, n, 4, 4)
            rel = np.einsum("knij,knj->kni", forms, qc)  # (k, n, 4)
            e = np.einsum("knfi,kni->knf", (rel @ m).reshape(k, n, 5, 4), rel)
            angles = np.empty((k, n, 3))
            np.arctan2(e[..., :2], e[..., 2:4], out=angles[..., :2])
            middle = e[..., 4] / np.einsum("kni,kni->kn", rel, rel)
            np.arcsin(np.clip(middle, -1.0, 1.0), out=angles[..., 2])
            out[:, dst] = angles.transpose(1, 0, 2).reshape(n, 3 * k)[:, src]
        out *= _DEGREES
        return out


class _JointAnglesStepper(Stateless):
    """Single-row JointAngles: the kernel of ``transform`` on one row."""

    def __init__(self, fitted: JointAngles):
        model = fitted.hand_model_
        self.n_in = 4 * model.n_sensors
        self.n_out = model.n_joints
        self._kernel = _JointAngleKernel(fitted)
        self._out = np.empty((1, model.n_joints))
        # |q|^2 within (1 +- tol)^2 of 1 <=> |q| within tol of 1
        self._norm2_tolerance = (1.0 + fitted.norm_tolerance) ** 2 - 1.0

    def step(self, row: np.ndarray) -> np.ndarray:
        q = row.reshape(1, -1, 4)
        # transform() refuses a zero or clearly non-unit quaternion; the step
        # answers NaN instead, which a control loop treats as sensor loss.
        norms2 = np.einsum("nki,nki->k", q, q)
        if np.any(np.abs(norms2 - 1.0) > self._norm2_tolerance):
            self._out[:] = np.nan
            return self._out[0]
        return self._kernel(q, self._out)[0]


_DEGREES = 180.0 / np.pi


JointAngles._stepper_class = _JointAnglesStepper
