"""The kinematic plan of a hand model: what forward and inverse kinematics loop over."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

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

    Examples
    --------
    >>> from handtool.hand import default_hand_model
    >>> plan = default_hand_model().kinematic_plan
    >>> plan.order[0], len(plan.edges), [g.seq for g in plan.groups]
    (0, 10, ['YZX'])
    """

    order: tuple[int, ...]
    parents: tuple[int, ...]
    edges: tuple[Edge, ...]
    groups: tuple[EdgeGroup, ...]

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
        return cls(order=order, parents=parents, edges=edges, groups=groups)


def _frozen(values: list[int]) -> NDArray[np.intp]:
    arr = np.array(values, dtype=np.intp)
    arr.flags.writeable = False
    return arr
