"""The one way handtool validates parameters (private, base layer).

Every parameter check is a scikit-learn constraint object (``Interval``,
``StrOptions``, ``HasMethods``, ``Options``). Estimators and transformers
declare them in ``_parameter_constraints`` and scikit-learn checks them at
``fit``; everything else (functions, device drivers and emulators, dataclass
configs, the CLI's flags) calls :func:`check_number` or :func:`check_option`,
which test a value against the same objects and word every refusal the same
way: the parameter, its value, what it must be and, where it helps, why.

This module is the only place outside the estimators that imports
``sklearn.utils._param_validation``, a private module: pyproject.toml bounds
scikit-learn from above and tests/test_borrowed_api.py checks these objects on
the installed version. Checks run in constructors and at ``fit``, never per
frame.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterable
from numbers import Integral, Real
from typing import Any

import numpy as np
from sklearn.utils._param_validation import HasMethods, Interval, Options, StrOptions

__all__ = [
    "HasMethods",
    "Interval",
    "Options",
    "StrOptions",
    "check_number",
    "check_numbers",
    "check_option",
]


@functools.lru_cache(maxsize=256)  # a few bounds, checked in many constructors
def _interval(
    low: float | None,
    high: float | None,
    inclusive: bool,
    high_inclusive: bool,
    integer: bool,
) -> Interval:
    kind = Integral if integer else Real
    if integer:  # scikit-learn wants integer bounds on an integer interval
        if low is not None:
            low = math.ceil(low) if inclusive else math.floor(low)
        high = None if high is None else int(high)
    closed = {
        (True, True): "both",
        (True, False): "left",
        (False, True): "right",
        (False, False): "neither",
    }[(low is not None and inclusive, high is not None and high_inclusive)]
    return Interval(kind, low, high, closed=closed)


def _bound_text(
    low: float | None, high: float | None, inclusive: bool, high_inclusive: bool
) -> str:
    if low is None and high is None:
        return ""
    if high is None:
        return f" {'>=' if inclusive else '>'} {low:g}"
    if low is None:
        return f" {'<=' if high_inclusive else '<'} {high:g}"
    return f" in {'[' if inclusive else '('}{low:g}, {high:g}{']' if high_inclusive else ')'}"


def _refusal(name: str, value: Any, must: str, why: str) -> ValueError:
    return ValueError(
        f"{name}={value!r} must be {must}" + (f" ({why})." if why else ".")
    )


def check_number(
    name: str,
    value: Any,
    *,
    low: float | None = 0.0,
    high: float | None = None,
    inclusive: bool = False,
    high_inclusive: bool = True,
    integer: bool = False,
    what: str | None = None,
    why: str = "",
) -> Any:
    """``value`` if it is a finite number within the bounds, else a ValueError.

    The bounds are a scikit-learn ``Interval``, the object estimators declare
    in their ``_parameter_constraints``.

    Parameters
    ----------
    name : str
        The parameter, as its caller names it (a CLI flag at the CLI).
    value : object
        What was given; a bool is not a number here.
    low : float or None, default=0.0
        The lower bound; None for none.
    high : float or None, default=None
        The upper bound; None for none.
    inclusive : bool, default=False
        Whether ``low`` itself is allowed.
    high_inclusive : bool, default=True
        Whether ``high`` itself is allowed.
    integer : bool, default=False
        Require an integer; the value is returned as an ``int``, otherwise
        as a ``float``.
    what : str or None, default=None
        What the value is, for the message ("a number of seconds"); by
        default "an integer" or "a finite number".
    why : str, default=""
        What the value means or what to do, added to the message.

    Returns
    -------
    value : float or int

    Raises
    ------
    ValueError
        Naming the parameter, the value and the bound.

    Examples
    --------
    >>> check_number("rate", 30)
    30.0
    >>> check_number("n_frames", 0, low=1, inclusive=True, integer=True)
    Traceback (most recent call last):
    ...
    ValueError: n_frames=0 must be an integer >= 1.
    >>> check_number("keep", 1.0, high=1, inclusive=True, high_inclusive=False)
    Traceback (most recent call last):
    ...
    ValueError: keep=1.0 must be a finite number in [0, 1).
    """
    constraint = _interval(low, high, inclusive, high_inclusive, integer)
    ok = not isinstance(value, bool) and constraint.is_satisfied_by(value)
    if not (ok and math.isfinite(value)):
        what = what or ("an integer" if integer else "a finite number")
        bound = _bound_text(low, high, inclusive, high_inclusive)
        raise _refusal(name, value, what + bound, why)
    return int(value) if integer else float(value)


def check_numbers(
    name: str,
    values: Any,
    *,
    low: float | None = 0.0,
    inclusive: bool = False,
    shape: tuple[int, ...] | None = None,
    what: str = "finite numbers",
    why: str = "",
) -> np.ndarray:
    """``values`` as a float array if every entry is a finite number above ``low``.

    The vector form of :func:`check_number`, for parameters such as a
    per-axis rate limit; the same bound, the same message.

    Parameters
    ----------
    name : str
        The parameter, as its caller names it.
    values : array-like
        What was given.
    low : float or None, default=0.0
        The lower bound; None for none.
    inclusive : bool, default=False
        Whether ``low`` itself is allowed.
    shape : tuple of int or None, default=None
        The shape the values must have, -1 for any length on an axis; None
        for any shape.
    what : str, default="finite numbers"
        What the values are, for the message ("4 finite numbers").
    why : str, default=""
        What the values mean or what to do, added to the message.

    Returns
    -------
    values : ndarray of float64

    Raises
    ------
    ValueError
        Naming the parameter, the values and the bound.

    Examples
    --------
    >>> check_numbers("max_rate", [360, 120], shape=(2,))
    array([360., 120.])
    >>> check_numbers("seconds", [0, 15], inclusive=True, shape=(-1,))
    array([ 0., 15.])
    >>> check_numbers("max_rate", [360, 0])
    Traceback (most recent call last):
    ...
    ValueError: max_rate=[360, 0] must be finite numbers > 0.
    >>> check_numbers("low", [0, 0, 0], low=None, shape=(4,), what="4 finite numbers")
    Traceback (most recent call last):
    ...
    ValueError: low=[0, 0, 0] must be 4 finite numbers.
    """
    try:
        arr = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        arr = np.full(1, np.nan)
    ok = shape is None or (
        arr.ndim == len(shape)
        and all(n in (-1, m) for n, m in zip(shape, arr.shape, strict=True))
    )
    ok = ok and bool(np.isfinite(arr).all())
    if low is not None:
        ok = ok and bool(np.all(arr >= low if inclusive else arr > low))
    if not ok:
        bound = _bound_text(low, None, inclusive, True)
        raise _refusal(name, values, what + bound, why)
    return arr


def check_option(
    name: str, value: Any, options: Iterable[Any], *, why: str = ""
) -> Any:
    """``value`` if it is one of ``options``, else a ValueError listing them.

    The options are a scikit-learn ``StrOptions`` (or ``Options`` for
    other values), the object estimators declare for a choice.

    Parameters
    ----------
    name : str
        The parameter, as its caller names it.
    value : object
        What was given.
    options : iterable
        The values allowed, listed in the message in this order.
    why : str, default=""
        What the choice means or what to do, added to the message.

    Returns
    -------
    value : object

    Raises
    ------
    ValueError
        Naming the parameter, the value and the options.

    Examples
    --------
    >>> check_option("poll", "bx", ["bx", "tx"])
    'bx'
    >>> check_option("poll", "gx", ["bx", "tx"])
    Traceback (most recent call last):
    ...
    ValueError: poll='gx' must be one of ['bx', 'tx'].
    """
    listed = list(options)
    kinds = {type(o) for o in listed}
    kind = kinds.pop() if len(kinds) == 1 else object
    # typed, so that 1 is not the option True
    constraint = StrOptions(set(listed)) if kind is str else Options(kind, set(listed))
    try:
        ok = constraint.is_satisfied_by(value)
    except TypeError:  # an unhashable value is none of the options
        ok = False
    if not ok:
        raise _refusal(name, value, f"one of {listed!r}", why)
    return value
