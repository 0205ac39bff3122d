"""HandModel, Sensor and Joint: the glove's structure and its kinematics."""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from .._quaternion import is_euler_seq
from ..exceptions import HandModelError
from ._io import model_from_dict, model_to_dict, read_model, write_model
from ._plan import Edge, KinematicPlan


@dataclass(frozen=True)
class Sensor:
    """One IMU site on the glove.

    Parameters
    ----------
    name : str
        Unique name, e.g. ``"ff_proximal"``.
    parent : str or None, default=None
        The sensor of the segment this one hangs from in the kinematic tree;
        ``None`` for the root (the forearm in the default model).
    description : str, default=""
        Where the sensor sits, for people.

    Examples
    --------
    >>> Sensor(name="hand", parent="forearm").parent
    'forearm'
    """

    name: str
    parent: str | None = None
    description: str = ""


@dataclass(frozen=True)
class Joint:
    """One joint angle, read from the rotation between two sensors.

    Parameters
    ----------
    name : str
        Unique joint name, e.g. ``"ff_j3"``.
    parent, child : str
        The two sensors; ``parent`` must be ``child``'s parent in the tree.
        The joint rotation is ``inv(R_parent) * R_child``.
    component : {0, 1, 2}
        Which angle of the Euler decomposition this joint is.
    seq : str, default="YZX"
        Euler sequence for scipy (upper case intrinsic, lower case
        extrinsic). Joints that share a parent/child pair share ``seq``.
    range_deg : tuple of float, default=(-180.0, 180.0)
        Physiological range in degrees, used by the simulator.
    description : str, default=""

    Examples
    --------
    >>> Joint(name="wr_j1", parent="forearm", child="hand", component=0).seq
    'YZX'
    """

    name: str
    parent: str
    child: str
    component: int
    seq: str = "YZX"
    range_deg: tuple[float, float] = (-180.0, 180.0)
    description: str = ""


@dataclass(frozen=True)
class HandModel:
    """IMU sites, kinematic tree and joint definitions of a glove.

    Parameters
    ----------
    sensors : sequence of Sensor
        The IMU sites, in the column order of the raw data: sensor ``i``
        occupies columns ``4*i .. 4*i+3`` as (w, x, y, z). Exactly one has
        no parent (the root).
    joints : sequence of Joint
        The joint angles, in output column order.
    reference_sensor : str or None, default=None
        The sensor whose mounting defines the anatomical axes in the
        static-pose calibration; defaults to the root's first child (the
        hand, in the default model), else the root.
    name : str, default="custom"

    Raises
    ------
    HandModelError
        Unknown sensor, cycle, several roots, duplicate names, a joint across
        sensors that are not parent and child, a bad component or sequence.

    Examples
    --------
    >>> from handtool.hand import default_hand_model
    >>> model = default_hand_model()
    >>> model.n_sensors, model.n_joints
    (12, 15)
    >>> model.joint_names[:4]
    ('ff_j1', 'ff_j2', 'ff_j3', 'ff_j4')
    """

    sensors: tuple[Sensor, ...]
    joints: tuple[Joint, ...]
    reference_sensor: str | None = None
    name: str = "custom"
    _plan: KinematicPlan = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "sensors", tuple(self.sensors))
        object.__setattr__(self, "joints", tuple(self.joints))
        self._validate()

    # ------------------------------------------------------------------ checks
    def _validate(self) -> None:
        if not self.sensors:
            raise HandModelError("a hand model needs at least one sensor.")
        names = [s.name for s in self.sensors]
        _reject_duplicates(names, "sensor")
        index = {n: i for i, n in enumerate(names)}
        for s in self.sensors:
            if s.parent is not None and s.parent not in index:
                raise HandModelError(
                    f"sensor {s.name!r} has unknown parent {s.parent!r}; "
                    f"known sensors: {names!r}."
                )
            if s.parent == s.name:
                raise HandModelError(f"sensor {s.name!r} is its own parent.")
        roots = [s.name for s in self.sensors if s.parent is None]
        if len(roots) != 1:
            raise HandModelError(
                f"the kinematic tree needs exactly one root sensor (no parent), "
                f"found {len(roots)}: {roots!r}."
            )
        order = _topological_order(self.sensors, index)

        _reject_duplicates([j.name for j in self.joints], "joint")
        if not self.joints:
            raise HandModelError("a hand model needs at least one joint.")
        edges: dict[tuple[str, str], list[tuple[int, Joint]]] = {}
        for out_col, j in enumerate(self.joints):
            for role, sensor in (("parent", j.parent), ("child", j.child)):
                if sensor not in index:
                    raise HandModelError(
                        f"joint {j.name!r} names unknown {role} sensor "
                        f"{sensor!r}; known sensors: {names!r}."
                    )
            if self.sensors[index[j.child]].parent != j.parent:
                raise HandModelError(
                    f"joint {j.name!r} spans {j.parent!r} -> {j.child!r}, but "
                    f"{j.child!r}'s parent in the tree is "
                    f"{self.sensors[index[j.child]].parent!r}."
                )
            if j.component not in (0, 1, 2):
                raise HandModelError(
                    f"joint {j.name!r} has component={j.component!r}; it must "
                    "be 0, 1 or 2 (the slot in the Euler sequence)."
                )
            if not is_euler_seq(j.seq):
                raise HandModelError(
                    f"joint {j.name!r} has seq={j.seq!r}; it must be three "
                    "axes from 'XYZ' (intrinsic) or 'xyz' (extrinsic) with no "
                    "two neighbours equal, e.g. 'YZX'."
                )
            lo, hi = j.range_deg
            if not lo < hi:
                raise HandModelError(
                    f"joint {j.name!r} has range_deg={j.range_deg!r}; the "
                    "lower bound must be below the upper bound."
                )
            edges.setdefault((j.parent, j.child), []).append((out_col, j))
        compiled = []
        for (p, c), members in edges.items():
            seqs = {j.seq for _, j in members}
            if len(seqs) > 1:
                raise HandModelError(
                    f"joints {[j.name for _, j in members]!r} share the pair "
                    f"{p!r} -> {c!r} but use different sequences {sorted(seqs)!r}."
                )
            comps = [j.component for _, j in members]
            if len(set(comps)) != len(comps):
                raise HandModelError(
                    f"joints {[j.name for _, j in members]!r} on {p!r} -> {c!r} "
                    f"read the same Euler component twice: {comps!r}."
                )
            cols = [-1, -1, -1]
            for out_col, j in members:
                cols[j.component] = out_col
            compiled.append(
                Edge(
                    parent=index[p],
                    child=index[c],
                    seq=members[0][1].seq,
                    columns=(cols[0], cols[1], cols[2]),
                )
            )
        parents = tuple(
            -1 if s.parent is None else index[s.parent] for s in self.sensors
        )
        plan = KinematicPlan.from_edges(order, parents, tuple(compiled))
        object.__setattr__(self, "_plan", plan)
        ref = self.reference_sensor
        if ref is not None and ref not in index:
            raise HandModelError(
                f"reference_sensor={ref!r} is not a sensor; known: {names!r}."
            )

    # -------------------------------------------------------------- properties
    @property
    def kinematic_plan(self) -> KinematicPlan:
        """The compiled tree: sensor order, joint edges, edges by Euler sequence.

        What forward and inverse kinematics loop over (here, in the
        simulator and in :class:`~handtool.preprocessing.JointAngles`);
        read-only.

        Examples
        --------
        >>> from handtool.hand import default_hand_model
        >>> edge = default_hand_model().kinematic_plan.edges[-1]
        >>> edge.parent, edge.child, edge.seq
        (0, 1, 'YZX')
        """
        return self._plan

    @property
    def sensor_names(self) -> tuple[str, ...]:
        """Sensor names in column order."""
        return tuple(s.name for s in self.sensors)

    @property
    def joint_names(self) -> tuple[str, ...]:
        """Joint names in output order."""
        return tuple(j.name for j in self.joints)

    @property
    def n_sensors(self) -> int:
        """Number of IMUs."""
        return len(self.sensors)

    @property
    def n_joints(self) -> int:
        """Number of joint angles."""
        return len(self.joints)

    @property
    def root(self) -> str:
        """The sensor at the root of the kinematic tree."""
        return self.sensors[self._plan.order[0]].name

    @property
    def axes_sensor(self) -> str:
        """The sensor whose mounting defines the anatomical axes."""
        if self.reference_sensor is not None:
            return self.reference_sensor
        root = self.root
        children = [s.name for s in self.sensors if s.parent == root]
        return children[0] if children else root

    @property
    def quaternion_feature_names(self) -> tuple[str, ...]:
        """Names of the ``4 * n_sensors`` raw columns, e.g. ``'hand_qw'``."""
        return tuple(f"{s}_q{c}" for s in self.sensor_names for c in "wxyz")

    @property
    def joint_ranges(self) -> NDArray[np.float64]:
        """Physiological ranges, shape (n_joints, 2), degrees."""
        return np.array([j.range_deg for j in self.joints], dtype=np.float64)

    def sensor_index(self, name: str) -> int:
        """Column block of a sensor (columns ``4*i .. 4*i+3``).

        Examples
        --------
        >>> from handtool.hand import default_hand_model
        >>> default_hand_model().sensor_index("hand")
        1
        """
        for i, s in enumerate(self.sensors):
            if s.name == name:
                return i
        raise HandModelError(
            f"unknown sensor {name!r}; known sensors: {list(self.sensor_names)!r}."
        )

    def edges(self) -> list[tuple[str, str]]:
        """(parent, child) sensor pairs of the kinematic tree, root first.

        Examples
        --------
        >>> from handtool.hand import default_hand_model
        >>> default_hand_model().edges()[0]
        ('forearm', 'hand')
        """
        return [
            (self.sensors[i].parent, self.sensors[i].name)  # type: ignore[misc]
            for i in self._plan.order[1:]
        ]

    # -------------------------------------------------------------- kinematics
    def joint_angles(
        self, orientations: Sequence[Rotation] | ArrayLike
    ) -> NDArray[np.float64]:
        """Read the joint angles from segment orientations.

        Parameters
        ----------
        orientations : sequence of Rotation, or array-like of shape (n, n_sensors, 4)
            Segment-to-world orientations: one stack of ``n`` rotations per
            sensor in sensor order, or unit quaternions (w, x, y, z).

        Returns
        -------
        angles : ndarray of shape (n, n_joints)
            Degrees.

        Examples
        --------
        >>> from handtool.hand import default_hand_model
        >>> model = default_hand_model()
        >>> angles = np.zeros((1, 15))
        >>> angles[0, model.joint_names.index("wr_j1")] = 30.0
        >>> quats = model.segment_quaternions(angles)
        >>> float(np.round(model.joint_angles(quats)[0, 13], 9))
        30.0
        """
        first = (
            orientations[0]
            if isinstance(orientations, Sequence) and len(orientations)
            else None
        )
        if isinstance(first, Rotation):
            rotations = cast(Sequence[Rotation], orientations)
            q = np.stack([r.as_quat(scalar_first=True) for r in rotations], axis=1)
        else:
            q = np.asarray(orientations, dtype=np.float64)
        if q.ndim != 3 or q.shape[1:] != (self.n_sensors, 4):
            raise ValueError(
                f"orientations must have shape (n_samples, {self.n_sensors}, 4), "
                f"got {q.shape!r}."
            )
        return self._plan.joint_angles(q)

    def segment_quaternions(
        self, angles: ArrayLike, root: Rotation | None = None
    ) -> NDArray[np.float64]:
        """Forward kinematics as (w, x, y, z) quaternions.

        Same as :meth:`segment_rotations`, stacked into an array (computed
        by :meth:`KinematicPlan.segment_quaternions
        <handtool.hand.KinematicPlan.segment_quaternions>`).

        Returns
        -------
        quaternions : ndarray of shape (n, n_sensors, 4)
            Canonical (w >= 0) unit quaternions, scalar first.

        Examples
        --------
        >>> from handtool.hand import default_hand_model
        >>> default_hand_model().segment_quaternions(np.zeros((1, 15)))[0, 0]
        array([1., 0., 0., 0.])
        """
        a = np.asarray(angles, dtype=np.float64)
        if a.ndim != 2 or a.shape[1] != self.n_joints:
            raise ValueError(
                f"angles must have shape (n_samples, {self.n_joints}), got {a.shape!r}."
            )
        q_root = None if root is None else root.as_quat(scalar_first=True)
        return self._plan.segment_quaternions(a, q_root)

    def segment_rotations(
        self, angles: ArrayLike, root: Rotation | None = None
    ) -> list[Rotation]:
        """Forward kinematics: segment orientations from joint angles.

        The Euler components no joint reads are zero; a tree edge without
        joints is rigid.

        Parameters
        ----------
        angles : array-like of shape (n, n_joints)
            Degrees, in joint order.
        root : Rotation or None, default=None
            Orientation of the root segment in the world (one, or a stack of
            ``n``); identity when ``None``.

        Returns
        -------
        rotations : list of Rotation
            One stack of ``n`` rotations per sensor, in sensor order.

        Examples
        --------
        >>> from handtool.hand import default_hand_model
        >>> model = default_hand_model()
        >>> rots = model.segment_rotations(np.zeros((2, 15)))
        >>> len(rots), len(rots[0])
        (12, 2)
        """
        q = self.segment_quaternions(angles, root)
        return [
            Rotation.from_quat(q[:, i], scalar_first=True) for i in range(q.shape[1])
        ]

    # ------------------------------------------------------------ persistence
    def to_dict(self) -> dict[str, Any]:
        """Plain-data form, as written by :meth:`save`.

        Examples
        --------
        >>> from handtool.hand import default_hand_model
        >>> d = default_hand_model().to_dict()
        >>> sorted(d)
        ['joints', 'name', 'reference_sensor', 'sensors']
        """
        return model_to_dict(self)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> HandModel:
        """Build a model from the form :meth:`to_dict` returns.

        Examples
        --------
        >>> from handtool.hand import default_hand_model
        >>> model = default_hand_model()
        >>> HandModel.from_dict(model.to_dict()) == model
        True
        """
        return model_from_dict(cls, data)

    def save(self, path: str | Path) -> Path:
        """Write the model to ``path`` as TOML (``.toml``) or JSON.

        Examples
        --------
        >>> import tempfile, pathlib
        >>> from handtool.hand import default_hand_model
        >>> with tempfile.TemporaryDirectory() as d:
        ...     p = default_hand_model().save(pathlib.Path(d) / "glove.toml")
        ...     HandModel.load(p).joint_names[-1]
        'wr_j2'
        """
        return write_model(self, path)

    @classmethod
    def load(cls, path: str | Path) -> HandModel:
        """Read a model written by :meth:`save` (TOML or JSON, by suffix).

        Raises
        ------
        HandModelError
            If the file does not parse or describes an invalid model.
        """
        return read_model(cls, path)


def _reject_duplicates(names: Iterable[str], what: str) -> None:
    seen: set[str] = set()
    for n in names:
        if n in seen:
            raise HandModelError(
                f"duplicate {what} name {n!r}; every {what} needs its own name."
            )
        seen.add(n)


def _topological_order(
    sensors: Sequence[Sensor], index: dict[str, int]
) -> tuple[int, ...]:
    children: dict[int, list[int]] = {i: [] for i in range(len(sensors))}
    root = -1
    for i, s in enumerate(sensors):
        if s.parent is None:
            root = i
        else:
            children[index[s.parent]].append(i)
    order = [root]
    for i in order:  # breadth first; grows while iterating
        order.extend(children[i])
    if len(order) != len(sensors):
        stuck = sorted(set(range(len(sensors))) - set(order))
        raise HandModelError(
            "the kinematic tree has a cycle: sensors "
            f"{[sensors[i].name for i in stuck]!r} never reach the root "
            f"{sensors[root].name!r}."
        )
    return tuple(order)
