"""The learning problem's container and its conventions (base layer).

:class:`Dataset` holds X, y, groups and t, whoever built it: the simulator
(:func:`handtool.datasets.make_hand_tool_dataset`) or the alignment of
recorded sessions (:func:`handtool.alignment.build_dataset`). The target
conventions live here too, so that every layer reads them from one place:

- :data:`TARGET_NAMES`: the target columns, the tool's roll, pitch and yaw
  relative to the wrist marker and its jaw, degrees;
- :data:`TOOL_EULER_SEQ` = ``"xyz"``: the Euler sequence of roll, pitch and
  yaw, extrinsic rotations about the wrist marker's x (roll), y (pitch) and
  z (yaw) axes (the same as intrinsic z-y'-x'', ``R = Rz(yaw) Ry(pitch)
  Rx(roll)``) of the tool marker's orientation relative to the wrist
  marker, ``inv(P_W) * P_T``; the tool's x axis runs along its shaft.

Quaternions are (w, x, y, z), scalar first, and angles are degrees.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ._json import json_default

__all__ = ["TARGET_NAMES", "TOOL_EULER_SEQ", "Dataset"]

#: Target columns: the tool's orientation relative to the wrist and its jaw, degrees.
TARGET_NAMES: tuple[str, ...] = ("roll", "pitch", "yaw", "jaw")
#: Euler sequence of the tool's roll/pitch/yaw relative to the wrist marker.
TOOL_EULER_SEQ = "xyz"
_FORMAT = "handtool.Dataset/1"


def _finite_2d(name: str, value: ArrayLike, n: int | None) -> NDArray[np.float64]:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2:
        raise ValueError(
            f"{name} must be 2-D (n_samples, n_columns), got shape {arr.shape!r}."
        )
    if n is not None and arr.shape[0] != n:
        raise ValueError(f"{name} has {arr.shape[0]} rows, but X has {n}.")
    bad = ~np.isfinite(arr)
    if bad.any():
        row, col = (int(v) for v in np.argwhere(bad)[0])
        raise ValueError(
            f"{name} must be free of NaN and infinity; {name}[{row}, {col}] = "
            f"{float(arr[row, col])!r} ({int(bad.any(axis=1).sum())} rows affected). Drop "
            "invalid rows before building a Dataset and count them in meta."
        )
    return arr


@dataclass(eq=False)
class Dataset:
    """A learning problem: features, targets and the session of every row.

    Built by :func:`~handtool.datasets.make_hand_tool_dataset` from the
    simulator, and by :func:`~handtool.alignment.build_dataset` from recorded
    sessions; both give the same container.

    Parameters
    ----------
    X : array-like of shape (n_samples, n_features)
        Joint angles (degrees) or quaternions (w, x, y, z per sensor, scalar
        first). No NaN: invalid rows are dropped (and counted in ``meta``)
        before a Dataset is built.
    y : array-like of shape (n_samples, n_targets)
        Measured targets: roll, pitch, yaw (degrees, :data:`TOOL_EULER_SEQ`
        relative to the wrist marker) and jaw (degrees).
    groups : array-like of int, shape (n_samples,)
        Session index of every row (for ``GroupKFold`` and friends); the
        names are ``meta["session_names"][group]``.
    t : array-like of shape (n_samples,)
        Seconds since the start of the row's session.
    feature_names : sequence of str
        One per column of X.
    target_names : sequence of str, default=("roll", "pitch", "yaw", "jaw")
    y_true : array-like of shape (n_samples, n_targets) or None, default=None
        Noise-free targets where known (simulated data), so the error floor
        of a model can be computed.
    meta : dict, default={}
        Anything else. Conventions: ``"session_names"`` (list of str, one
        per group index), ``"rows"`` (dict of per-row arrays, e.g. the task
        or a count of masked inputs; sliced and joined with the rows),
        ``"static_poses"`` (session name -> static-pose reference, see
        :attr:`static_poses`), ``"source"``, ``"rate"``,
        ``"representation"``, and counts of dropped rows. Top-level numpy
        arrays survive :meth:`save`; every other value must be
        JSON-serialisable.

    Examples
    --------
    >>> ds = Dataset(X=np.zeros((3, 2)), y=np.ones((3, 4)), groups=[0, 0, 1],
    ...              t=[0.0, 0.1, 0.0], feature_names=["a", "b"])
    >>> len(ds), ds.n_sessions, ds.session_names
    (3, 2, ('session0', 'session1'))
    >>> Dataset.concatenate([ds, ds.select([0])]).groups.tolist()
    [0, 0, 1, 0]
    """

    X: NDArray[np.float64]
    y: NDArray[np.float64]
    groups: NDArray[np.int64]
    t: NDArray[np.float64]
    feature_names: tuple[str, ...]
    target_names: tuple[str, ...] = TARGET_NAMES
    y_true: NDArray[np.float64] | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.X = _finite_2d("X", self.X, None)
        n = self.X.shape[0]
        self.y = _finite_2d("y", self.y, n)
        if self.y_true is not None:
            self.y_true = _finite_2d("y_true", self.y_true, n)
            if self.y_true.shape != self.y.shape:
                raise ValueError(
                    f"y_true has shape {self.y_true.shape!r}, but y has {self.y.shape!r}."
                )
        groups = np.asarray(self.groups)
        if groups.shape != (n,):
            raise ValueError(f"groups must have shape ({n},), got {groups.shape!r}.")
        if n and not np.issubdtype(groups.dtype, np.integer):
            raise ValueError(
                f"groups must be integer session indices, got dtype {groups.dtype!r}; "
                "map session names to indices and keep the names in "
                "meta['session_names']."
            )
        self.groups = groups.astype(np.int64)
        if n and self.groups.min() < 0:
            raise ValueError(f"groups must be >= 0, got {int(self.groups.min())!r}.")
        t = np.asarray(self.t, dtype=np.float64)
        if t.shape != (n,) or not np.isfinite(t).all():
            raise ValueError(
                f"t must be finite with shape ({n},), got shape {t.shape!r}."
            )
        self.t = t
        self.feature_names = tuple(str(f) for f in self.feature_names)
        self.target_names = tuple(str(f) for f in self.target_names)
        if len(self.feature_names) != self.X.shape[1]:
            raise ValueError(
                f"feature_names has {len(self.feature_names)} names, but X has "
                f"{self.X.shape[1]} columns."
            )
        if len(self.target_names) != self.y.shape[1]:
            raise ValueError(
                f"target_names has {len(self.target_names)} names, but y has "
                f"{self.y.shape[1]} columns."
            )
        self.meta = dict(self.meta)
        rows = self.meta.get("rows")
        if rows is not None:
            fixed = {}
            for key, value in dict(rows).items():
                arr = np.asarray(value)
                if arr.ndim == 0 or arr.shape[0] != n:
                    raise ValueError(
                        f"meta['rows'][{key!r}] must have {n} rows (one per sample), "
                        f"got shape {arr.shape!r}."
                    )
                fixed[str(key)] = arr
            self.meta["rows"] = fixed
        names = self.meta.get("session_names")
        if names is not None:
            self.meta["session_names"] = [str(s) for s in names]
            if n and int(self.groups.max()) >= len(names):
                raise ValueError(
                    f"groups go up to {int(self.groups.max())}, but meta['session_names'] "
                    f"names only {len(names)} sessions."
                )

    # ------------------------------------------------------------- basics
    def __len__(self) -> int:
        return int(self.X.shape[0])

    def __repr__(self) -> str:
        return (
            f"Dataset(n={len(self)}, n_features={self.X.shape[1]}, "
            f"targets={list(self.target_names)!r}, sessions={self.n_sessions})"
        )

    @property
    def session_names(self) -> tuple[str, ...]:
        """Name of each group index (``"session<k>"`` unless ``meta`` names them)."""
        names = self.meta.get("session_names")
        if names is not None:
            return tuple(names)
        count = int(self.groups.max()) + 1 if len(self) else 0
        return tuple(f"session{k}" for k in range(count))

    @property
    def static_poses(self) -> dict[str, NDArray[np.float64]]:
        """The static-pose reference of each session that has one, by session name.

        48 values per session (w, x, y, z per IMU, scalar first) for
        ``JointAngles(static_pose=...)`` on quaternion X: ``meta["static_poses"]``
        (session name -> pose, as the alignment stores it), else the
        simulator's ``meta["static_pose"]`` (one row per group index). Empty
        when the data set holds none.

        Examples
        --------
        >>> ds = Dataset(X=np.zeros((2, 1)), y=np.zeros((2, 4)), groups=[0, 1],
        ...              t=[0.0, 0.0], feature_names=["a"],
        ...              meta={"static_poses": {"session1": [1.0, 0.0, 0.0, 0.0]}})
        >>> {k: v.tolist() for k, v in ds.static_poses.items()}
        {'session1': [1.0, 0.0, 0.0, 0.0]}
        """
        by_name = self.meta.get("static_poses")
        if by_name is not None:
            return {str(k): np.asarray(v, dtype=np.float64) for k, v in by_name.items()}
        stacked = self.meta.get("static_pose")
        if stacked is None:
            return {}
        arr = np.asarray(stacked, dtype=np.float64)
        names = self.session_names
        if arr.ndim == 1 and len(names) == 1:
            return {names[0]: arr}
        if arr.ndim != 2 or arr.shape[0] != len(names):
            raise ValueError(
                f"meta['static_pose'] has shape {arr.shape!r}, not one row per "
                f"session of {list(names)!r}; store the poses by session name in "
                "meta['static_poses'] instead."
            )
        return {name: arr[g] for g, name in enumerate(names)}

    @property
    def n_sessions(self) -> int:
        """Number of distinct sessions among the rows."""
        return int(np.unique(self.groups).size)

    def select(self, index: ArrayLike | slice) -> Dataset:
        """The rows picked by a boolean mask, indices or a slice.

        Group indices and session names are kept as they are.
        """
        idx = index if isinstance(index, slice) else np.asarray(index)
        meta = dict(self.meta)
        if "rows" in meta:
            meta["rows"] = {k: v[idx] for k, v in meta["rows"].items()}
        meta.setdefault("session_names", list(self.session_names))
        return Dataset(
            X=self.X[idx],
            y=self.y[idx],
            groups=self.groups[idx],
            t=self.t[idx],
            feature_names=self.feature_names,
            target_names=self.target_names,
            y_true=None if self.y_true is None else self.y_true[idx],
            meta=meta,
        )

    # -------------------------------------------------------------- joining
    @classmethod
    def concatenate(cls, datasets: Sequence[Dataset]) -> Dataset:
        """Stack datasets row-wise.

        Sessions are matched by name (``session_names``): the same name is
        the same group, new names get new indices. ``meta["rows"]`` must have
        the same keys in every part and is joined; the parts'
        :attr:`static_poses` are merged into ``meta["static_poses"]`` by
        session name; other ``meta`` keys whose values agree across parts are
        kept, and every part's own ``meta`` (less rows and names) is listed in
        ``meta["parts"]``. ``y_true`` is kept only if every part has it.
        """
        parts = list(datasets)
        if not parts:
            raise ValueError("datasets must hold at least one Dataset.")
        first = parts[0]
        for k, d in enumerate(parts):
            if not isinstance(d, Dataset):
                raise ValueError(
                    f"datasets[{k}] is a {type(d).__name__}, not a Dataset."
                )
            if (
                d.feature_names != first.feature_names
                or d.target_names != first.target_names
            ):
                raise ValueError(
                    f"datasets[{k}] has features {list(d.feature_names)[:3]!r}... and "
                    f"targets {list(d.target_names)!r}, which differ from datasets[0]'s; "
                    "only datasets with the same columns can be joined."
                )
        names: list[str] = []
        index: dict[str, int] = {}
        groups = []
        for d in parts:
            local = d.session_names
            remap = np.empty(len(local), dtype=np.int64)
            for g, name in enumerate(local):
                if name not in index:
                    index[name] = len(names)
                    names.append(name)
                remap[g] = index[name]
            groups.append(remap[d.groups] if len(d) else d.groups)
        row_keys = [set(d.meta.get("rows", {})) for d in parts]
        if any(keys != row_keys[0] for keys in row_keys):
            raise ValueError(
                f"meta['rows'] keys differ between datasets: {[sorted(k) for k in row_keys]!r}."
            )
        plain = [
            {
                k: v
                for k, v in d.meta.items()
                if k not in ("rows", "session_names", "parts")
            }
            for d in parts
        ]
        poses: dict[str, NDArray[np.float64]] = {}
        for k, d in enumerate(parts):
            for name, pose in d.static_poses.items():
                if name in poses and not _same(poses[name], pose):
                    raise ValueError(
                        f"session {name!r} has a different static pose in datasets[{k}] "
                        "than in an earlier part; one session has one pose."
                    )
                poses[name] = pose
        shared = {
            k: v
            for k, v in plain[0].items()
            if k not in ("static_pose", "static_poses")
            and all(k in p and _same(p[k], v) for p in plain[1:])
        }
        meta: dict[str, Any] = {**shared, "session_names": names, "parts": plain}
        if poses:
            meta["static_poses"] = {k: v.tolist() for k, v in poses.items()}
        if row_keys[0]:
            meta["rows"] = {
                k: np.concatenate([d.meta["rows"][k] for d in parts])
                for k in row_keys[0]
            }
        have_truth = all(d.y_true is not None for d in parts)
        return cls(
            X=np.concatenate([d.X for d in parts]),
            y=np.concatenate([d.y for d in parts]),
            groups=np.concatenate(groups),
            t=np.concatenate([d.t for d in parts]),
            feature_names=first.feature_names,
            target_names=first.target_names,
            y_true=np.concatenate([d.y_true for d in parts]) if have_truth else None,  # type: ignore[misc]
            meta=meta,
        )

    # ---------------------------------------------------------- persistence
    def save(self, path: str | Path) -> Path:
        """Write the dataset to a compressed ``.npz`` file.

        Returns
        -------
        path : Path
            The file written (``.npz`` is appended when missing).

        Examples
        --------
        >>> import tempfile, pathlib
        >>> ds = Dataset(X=np.eye(2), y=np.zeros((2, 4)), groups=[0, 1], t=[0.0, 0.0],
        ...              feature_names=["a", "b"], meta={"source": "doc"})
        >>> with tempfile.TemporaryDirectory() as d:
        ...     back = Dataset.load(ds.save(pathlib.Path(d) / "ds"))
        >>> back.meta["source"], back.X.tolist()
        ('doc', [[1.0, 0.0], [0.0, 1.0]])
        """
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        arrays: dict[str, NDArray[Any]] = {
            "X": self.X,
            "y": self.y,
            "groups": self.groups,
            "t": self.t,
            "feature_names": np.array(self.feature_names, dtype=str),
            "target_names": np.array(self.target_names, dtype=str),
        }
        if self.y_true is not None:
            arrays["y_true"] = self.y_true
        plain: dict[str, Any] = {}
        for key, value in self.meta.items():
            if key == "rows":
                for rk, rv in value.items():
                    arrays[f"rows::{rk}"] = rv
            elif isinstance(value, np.ndarray):
                arrays[f"meta::{key}"] = value
            else:
                plain[key] = value
        try:
            text = json.dumps({"format": _FORMAT, "meta": plain}, default=json_default)
        except TypeError as err:
            raise ValueError(
                f"Dataset.meta must hold JSON-serialisable values or numpy arrays: {err}"
            ) from None
        arrays["header"] = np.array(text)
        with open(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        return path

    @classmethod
    def load(cls, path: str | Path) -> Dataset:
        """Read a file written by :meth:`save`."""
        path = Path(path)
        with np.load(path, allow_pickle=False) as npz:
            if "header" not in npz.files:
                raise ValueError(
                    f"{str(path)!r} is not a handtool Dataset file (no header)."
                )
            header = json.loads(str(npz["header"]))
            if header.get("format") != _FORMAT:
                raise ValueError(
                    f"{str(path)!r} has format {header.get('format')!r}; this handtool "
                    f"reads {_FORMAT!r}."
                )
            meta = dict(header["meta"])
            rows = {}
            for key in npz.files:
                if key.startswith("rows::"):
                    rows[key[6:]] = npz[key]
                elif key.startswith("meta::"):
                    meta[key[6:]] = npz[key]
            if rows:
                meta["rows"] = rows
            return cls(
                X=npz["X"],
                y=npz["y"],
                groups=npz["groups"],
                t=npz["t"],
                feature_names=tuple(npz["feature_names"].tolist()),
                target_names=tuple(npz["target_names"].tolist()),
                y_true=npz["y_true"] if "y_true" in npz.files else None,
                meta=meta,
            )

    def to_csv(self, path: str | Path) -> Path:
        """Write one row per sample: t, session, features, targets, true targets.

        The session column holds the session name. Numbers are written with
        nine significant digits.

        Examples
        --------
        >>> import tempfile, pathlib
        >>> ds = Dataset(X=[[1.5]], y=[[1, 2, 3, 4]], groups=[0], t=[0.25],
        ...              feature_names=["ff_j1"])
        >>> with tempfile.TemporaryDirectory() as d:
        ...     text = ds.to_csv(pathlib.Path(d) / "ds.csv").read_text()
        >>> print(text.splitlines()[0])
        t,session,ff_j1,roll,pitch,yaw,jaw
        >>> print(text.splitlines()[1])
        0.25,session0,1.5,1,2,3,4
        """
        path = Path(path)
        columns = ["t", "session", *self.feature_names, *self.target_names]
        blocks = [self.X, self.y]
        if self.y_true is not None:
            columns += [f"{name}_true" for name in self.target_names]
            blocks.append(self.y_true)
        numbers = (
            np.column_stack(blocks) if len(self) else np.empty((0, len(columns) - 2))
        )
        names = np.asarray(self.session_names, dtype=object)
        with open(path, "w", encoding="utf-8", newline="") as fh:
            fh.write(",".join(columns) + "\n")
            for i in range(len(self)):
                cells = [f"{self.t[i]:.9g}", str(names[self.groups[i]])]
                cells += [f"{v:.9g}" for v in numbers[i]]
                fh.write(",".join(cells) + "\n")
        return path

    @classmethod
    def from_csv(
        cls,
        path: str | Path,
        *,
        target_names: Sequence[str] = TARGET_NAMES,
        feature_names: Sequence[str] | None = None,
    ) -> Dataset:
        """Read a CSV written by :meth:`to_csv` (``handtool align --csv``).

        Columns: ``t``, ``session`` (the session's name), the features, the
        targets, and optionally the true targets (``<target>_true``).
        Sessions are numbered in the order they first appear.

        Parameters
        ----------
        path : str or Path
        target_names : sequence of str, default=("roll", "pitch", "yaw", "jaw")
            The target columns.
        feature_names : sequence of str or None, default=None
            The feature columns, in order; None takes every column between
            ``session`` and the first target.

        Returns
        -------
        dataset : Dataset
            ``meta`` holds the session names and the source; calibrations
            (static poses) and the rest of ``meta`` are not part of a CSV:
            use :meth:`save` / :meth:`load` to keep them.

        Raises
        ------
        ValueError
            A column is missing, one is not expected, or a cell is not a number.

        Examples
        --------
        >>> import tempfile, pathlib
        >>> ds = Dataset(X=[[1.5], [2.5]], y=[[1, 2, 3, 4]] * 2, groups=[0, 1],
        ...              t=[0.25, 0.0], feature_names=["ff_j1"],
        ...              meta={"session_names": ["a", "b"]})
        >>> with tempfile.TemporaryDirectory() as d:
        ...     back = Dataset.from_csv(ds.to_csv(pathlib.Path(d) / "ds.csv"))
        >>> back.X.tolist(), back.session_names, back.feature_names
        ([[1.5], [2.5]], ('a', 'b'), ('ff_j1',))
        """
        import csv

        path = Path(path)
        with open(path, encoding="utf-8", newline="") as fh:
            reader = csv.reader(fh)
            header = next(reader, None)
            rows = list(reader)
        where = f"{str(path)!r}"
        if not header:
            raise ValueError(f"{where} is empty; expected a CSV from Dataset.to_csv.")
        header = [h.strip() for h in header]
        targets = list(target_names)
        truth = [f"{n}_true" for n in targets]
        missing = [c for c in ("t", "session", *targets) if c not in header]
        if missing:
            raise ValueError(
                f"{where} lacks the column(s) {missing!r}; a data set CSV has t, "
                f"session, the features, then {', '.join(targets)} (as written by "
                f"Dataset.to_csv / 'handtool align --csv'). Its columns: {header!r}."
            )
        if feature_names is None:
            start = header.index("session") + 1
            stop = min(header.index(n) for n in targets)
            features = header[start:stop]
        else:
            features = list(feature_names)
        lacking = [c for c in features if c not in header]
        if lacking:
            raise ValueError(f"{where} lacks the feature column(s) {lacking!r}.")
        has_truth = all(c in header for c in truth)
        known = {"t", "session", *features, *targets, *(truth if has_truth else [])}
        extra = [c for c in header if c not in known]
        if extra:
            raise ValueError(
                f"{where} has column(s) {extra!r} that are neither t, session, a "
                f"feature ({len(features)} between session and the targets) nor a "
                f"target {targets!r} or its _true column; remove them, or name the "
                "features with feature_names=."
            )
        if not features:
            raise ValueError(
                f"{where} has no feature columns between session and the targets."
            )
        index = {c: i for i, c in enumerate(header)}
        names: list[str] = []
        groups = np.empty(len(rows), dtype=np.int64)
        numbers = np.empty((len(rows), len(header)))
        numeric = [i for c, i in index.items() if c != "session"]
        for r, row in enumerate(rows):
            if len(row) != len(header):
                raise ValueError(
                    f"{where} line {r + 2} has {len(row)} cells, the header {len(header)}."
                )
            name = row[index["session"]]
            if name not in names:
                names.append(name)
            groups[r] = names.index(name)
            try:
                numbers[r, numeric] = [float(row[i]) for i in numeric]
            except ValueError as err:
                raise ValueError(f"{where} line {r + 2}: {err}.") from None

        def block(cols: Sequence[str]) -> NDArray[np.float64]:
            return numbers[:, [index[c] for c in cols]]

        meta: dict[str, Any] = {"session_names": names, "source": str(path)}
        return cls(
            X=block(features),
            y=block(targets),
            groups=groups,
            t=numbers[:, index["t"]],
            feature_names=tuple(features),
            target_names=tuple(targets),
            y_true=block(truth) if has_truth else None,
            meta=meta,
        )


def _same(a: Any, b: Any) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return (
            isinstance(a, np.ndarray)
            and isinstance(b, np.ndarray)
            and a.shape == b.shape
            and bool(np.all(a == b))
        )
    try:
        return bool(a == b)
    except Exception:
        return False
