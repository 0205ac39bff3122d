"""The kinematic plan of a hand model, and the kinematics that loop over it.

Forward kinematics (joint angles -> segment orientations) and inverse
kinematics (segment orientations -> joint angles) run on the quaternion
kernels of :mod:`handtool._quaternion`, as every rotation in handtool does.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .._quaternion import (
    Components,
    euler_components,
    mul_components,
    qcanonical,
    qconj,
    qmul,
    qto_euler,
)

__all__ = ["Edge", "EdgeGroup", "KinematicPlan"]


@dataclass(frozen=True)
class Edge:
    """One edge of the kinematic tree and the joints read from it.

    Parameters
    ----------
    parent, child : int
        Sensor indices (column blocks) of the edge's two segments.
    seq : str
        The Euler sequence of the edge's joints.
    columns : tuple of int
        For each of the three Euler components, the joint (output column)
        that reads it, or -1 where no joint does.

    Examples
    --------
    >>> Edge(parent=0, child=1, seq="YZX", columns=(13, -1, 14)).columns[2]
    14
    """

    parent: int
    child: int
    seq: str
    columns: tuple[int, int, int]


@dataclass(frozen=True)
class EdgeGroup:
    """The edges that share an Euler sequence, for whole-array kinematics.

    Parameters
    ----------
    seq : str
        The Euler sequence of every edge in the group.
    parents, children : ndarray of int, shape (n_edges,)
        Sensor indices of the edges' two segments (read-only arrays).
    columns : tuple of tuple of int
        :attr:`Edge.columns` of each edge.
    """

    seq: str
    parents: NDArray[np.intp]
    children: NDArray[np.intp]
    columns: tuple[tuple[int, int, int], ...]


@dataclass(frozen=True)
class KinematicPlan:
    """A hand model's tree, compiled: sensor order, edges, edges by sequence.

    Read-only (frozen, with read-only arrays); :attr:`HandModel.kinematic_plan
    <handtool.hand.HandModel.kinematic_plan>` builds it once per model.

    Parameters
    ----------
    order : tuple of int
        Sensor indices in topological order, root first: a sensor comes
        after its parent.
    parents : tuple of int
        The parent's sensor index of every sensor, -1 for the root.
    edges : tuple of Edge
        The tree edges that carry joints, in the order joints first name them.
    groups : tuple of EdgeGroup
        :attr:`edges` grouped by Euler sequence.
    n_joints : int
        Joint angles the edges carry (output columns).

    Examples
    --------
    >>> import numpy as np
    >>> from handtool.hand import default_hand_model
    >>> plan = default_hand_model().kinematic_plan
    >>> plan.order[0], len(plan.edges), [g.seq for g in plan.groups]
    (0, 10, ['YZX'])
    >>> q = plan.segment_quaternions(np.zeros((1, plan.n_joints)))
    >>> q.shape, float(np.abs(plan.joint_angles(q)).max())
    ((1, 12, 4), 0.0)
    """

    order: tuple[int, ...]
    parents: tuple[int, ...]
    edges: tuple[Edge, ...]
    groups: tuple[EdgeGroup, ...]
    n_joints: int

    @classmethod
    def from_edges(
        cls, order: tuple[int, ...], parents: tuple[int, ...], edges: tuple[Edge, ...]
    ) -> KinematicPlan:
        """The plan of a tree, with the edges grouped by sequence."""
        by_seq: dict[str, list[Edge]] = {}
        for edge in edges:
            by_seq.setdefault(edge.seq, []).append(edge)
        groups = tuple(
            EdgeGroup(
                seq=seq,
                parents=_frozen([e.parent for e in members]),
                children=_frozen([e.child for e in members]),
                columns=tuple(e.columns for e in members),
            )
            for seq, members in by_seq.items()
        )
        n_joints = sum(c >= 0 for e in edges for c in e.columns)
        return cls(
            order=order, parents=parents, edges=edges, groups=groups, n_joints=n_joints
        )

    # ------------------------------------------------------------- kinematics
    def segment_components(
        self, angles_deg: ArrayLike, root: ArrayLike | None = None
    ) -> list[Components | None]:
        """Forward kinematics as per-sensor (w, x, y, z) component arrays.

        The hot-path form of :meth:`segment_quaternions` (the simulator's):
        one tuple of four contiguous (n,) arrays per sensor, ``None`` for a
        sensor at the identity (the root without ``root``, and everything
        rigidly attached to it).

        Parameters
        ----------
        angles_deg : array-like of shape (n, n_joints)
            Joint angles, degrees.
        root : array-like of shape (n, 4) or (4,), optional
            World orientation of the root segment, (w, x, y, z).

        Returns
        -------
        components : list of tuple or None
            One per sensor, in sensor order.
        """
        a = np.asarray(angles_deg, dtype=np.float64)
        n = a.shape[0]
        rad = np.radians(a.T)  # (n_joints, n)
        rel: dict[int, Components] = {}
        for edge in self.edges:
            rel[edge.child] = euler_components(
                edge.seq, [rad[col] if col >= 0 else None for col in edge.columns], n
            )
        comps: list[Components | None] = [None] * len(self.parents)
        if root is not None:
            r = np.broadcast_to(np.asarray(root, dtype=np.float64), (n, 4))
            comps[self.order[0]] = tuple(
                np.ascontiguousarray(r[:, k]) for k in range(4)
            )  # type: ignore[assignment]
        for i in self.order[1:]:
            parent = comps[self.parents[i]]
            if i not in rel:
                comps[i] = parent
            elif parent is None:
                comps[i] = rel[i]
            else:
                comps[i] = mul_components(parent, rel[i])
        return comps

    def segment_quaternions(
        self, angles_deg: ArrayLike, root: ArrayLike | None = None
    ) -> NDArray[np.float64]:
        """Forward kinematics: segment-to-world quaternions, shape (n, n_sensors, 4).

        Canonical (w >= 0) unit quaternions, scalar first; see
        :meth:`segment_components` for the arguments.
        """
        a = np.asarray(angles_deg, dtype=np.float64)
        out = np.empty((a.shape[0], len(self.parents), 4))
        for i, q in enumerate(self.segment_components(a, root)):
            if q is None:
                out[:, i] = (1.0, 0.0, 0.0, 0.0)
            else:
                for k in range(4):
                    out[:, i, k] = q[k]
        return qcanonical(out)

    def joint_angles(self, quaternions: ArrayLike) -> NDArray[np.float64]:
        """Inverse kinematics: joint angles (n, n_joints), degrees, of segment quaternions.

        Each joint is a component of the Euler decomposition of its edge's
        rotation ``inv(q_parent) * q_child``.

        Parameters
        ----------
        quaternions : array-like of shape (n, n_sensors, 4)
            Segment-to-world orientations, (w, x, y, z); any norm.

        Returns
        -------
        angles : ndarray of shape (n, n_joints)
        """
        q = np.asarray(quaternions, dtype=np.float64)
        out = np.empty((q.shape[0], self.n_joints))
        for group in self.groups:
            rel = qmul(qconj(q[:, group.parents]), q[:, group.children])
            euler = qto_euler(rel, group.seq)  # (n, n_edges, 3)
            for e, edge_cols in enumerate(group.columns):
                for k, col in enumerate(edge_cols):
                    if col >= 0:
                        out[:, col] = euler[:, e, k]
        return out


def _frozen(values: list[int]) -> NDArray[np.intp]:
    arr = np.array(values, dtype=np.intp)
    arr.flags.writeable = False
    return arr
