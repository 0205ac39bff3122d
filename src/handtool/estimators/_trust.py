"""Which types a model file may hold without the user's say-so, and checks on what they hold.

skops rebuilds an object either as ``cls.__new__`` plus ``__setstate__`` or
by *calling* the named type with arguments from the file
(``ConstructorFromReduceNode``). Trusting a whole package by name would
therefore let a file call any function in it: ``sklearn.utils._testing``
has one that runs a Python script. So trust is given per type, to classes
whose construction only stores data: scikit-learn-style estimators (their
``__init__`` stores parameters, by scikit-learn's own rule), a few named
value classes, and numpy's array, dtype, scalar and random-state types.
Functions are never trusted implicitly (skops itself trusts numpy and scipy
ufuncs).

scikit-learn's ``Tree`` indexes its node array without bounds checks, so
skops does not trust it by default: a crafted file could crash the process
at the first prediction. handtool trusts it and checks every loaded tree's
nodes instead (:func:`check_loaded_trees`), before the model is returned.
"""

from __future__ import annotations

import importlib
from typing import Any

import numpy as np

__all__ = ["check_loaded_trees", "is_trusted_type"]

#: Non-estimator classes of scikit-learn and handtool that a fitted model
#: holds; each is built from plain data and runs nothing on construction.
_VALUE_CLASSES = frozenset(
    {
        "sklearn.neural_network._stochastic_optimizers.AdamOptimizer",
        "sklearn.neural_network._stochastic_optimizers.SGDOptimizer",
        "sklearn.tree._tree.Tree",
        "handtool.hand._model.HandModel",
        "handtool.hand._model.Joint",
        "handtool.hand._model.Sensor",
    }
)
_ESTIMATOR_PACKAGES = ("handtool", "sklearn")
_NUMPY_BASES = (
    np.ndarray,
    np.dtype,
    np.generic,
    np.random.Generator,
    np.random.RandomState,
    np.random.BitGenerator,
)


def _resolve(type_name: str) -> Any:
    module, _, attr = type_name.rpartition(".")
    if not module:
        return None
    try:
        obj: Any = importlib.import_module(module)
    except ImportError:
        return None
    for part in attr.split("."):
        obj = getattr(obj, part, None)
    return obj


def is_trusted_type(type_name: str) -> bool:
    """Whether a model file may hold ``type_name`` without the user's say-so.

    Parameters
    ----------
    type_name : str
        A fully qualified name as :func:`skops.io.get_untrusted_types` gives it.

    Returns
    -------
    trusted : bool

    Examples
    --------
    >>> is_trusted_type("sklearn.linear_model._ridge.Ridge")
    True
    >>> is_trusted_type("numpy.float64")
    True
    >>> is_trusted_type("sklearn.utils._testing.assert_run_python_script_without_output")
    False
    >>> is_trusted_type("os.system")
    False
    """
    root = type_name.split(".", 1)[0]
    if root not in (*_ESTIMATOR_PACKAGES, "numpy"):
        return False
    obj = _resolve(type_name)
    if not isinstance(obj, type):
        return False  # a function, a module, or nothing at all
    if f"{obj.__module__}.{obj.__qualname__}" != type_name:
        return False  # reached through a re-export under another name
    if root == "numpy":
        return issubclass(obj, _NUMPY_BASES)
    from sklearn.base import BaseEstimator

    return issubclass(obj, BaseEstimator) or type_name in _VALUE_CLASSES


_LEAF = -1
_UNDEFINED_FEATURE = -2


def _check_tree(tree: Any, where: str) -> None:
    nodes = tree.__getstate__()["nodes"]
    n = int(tree.node_count)
    left = np.asarray(nodes["left_child"])
    right = np.asarray(nodes["right_child"])
    feature = np.asarray(nodes["feature"])
    index = np.arange(n)
    leaf = left == _LEAF
    internal = ~leaf
    problems = []
    if len(nodes) != n or n < 1:
        problems.append(f"{len(nodes)} nodes for a node count of {n}")
    elif tree.value.shape[0] != n:
        problems.append(f"{tree.value.shape[0]} node values for {n} nodes")
    elif np.any((right == _LEAF) != leaf):
        problems.append("a node with only one child")
    elif np.any((left[internal] <= index[internal]) | (left[internal] >= n)) or np.any(
        (right[internal] <= index[internal]) | (right[internal] >= n)
    ):
        problems.append("a child index outside the tree (or pointing back)")
    elif np.any((feature[internal] < 0) | (feature[internal] >= tree.n_features)):
        problems.append(f"a feature index outside 0..{tree.n_features - 1}")
    elif np.any(feature[leaf] != _UNDEFINED_FEATURE):
        problems.append("a leaf that splits on a feature")
    if problems:
        raise ValueError(f"{where} holds a malformed decision tree: {problems[0]}")


def check_loaded_trees(model: Any, where: str) -> None:
    """Check every scikit-learn ``Tree`` reachable from ``model``; ValueError if malformed.

    Parameters
    ----------
    model : object
        A freshly loaded model.
    where : str
        What to call the file in the error.

    Examples
    --------
    >>> import numpy as np
    >>> from sklearn.tree import DecisionTreeRegressor
    >>> tree = DecisionTreeRegressor(max_depth=2).fit(np.eye(4), np.arange(4.0))
    >>> check_loaded_trees(tree, "model.handtool")  # a sound tree passes
    """
    from sklearn.tree._tree import Tree

    seen: set[int] = set()
    stack = [model]
    while stack:
        obj = stack.pop()
        if id(obj) in seen or isinstance(obj, str | bytes | np.ndarray | np.generic):
            continue
        seen.add(id(obj))
        if isinstance(obj, Tree):
            _check_tree(obj, where)
        elif isinstance(obj, dict):
            stack.extend(obj.values())
        elif isinstance(obj, list | tuple | set | frozenset):
            stack.extend(obj)
        elif hasattr(obj, "__dict__") and not isinstance(obj, type):
            stack.extend(vars(obj).values())
