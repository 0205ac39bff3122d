"""Checks of numeric parameters outside scikit-learn estimators (private, base layer).

Estimators and transformers declare ``_parameter_constraints`` (scikit-learn's
validation); everything else checks a number with :func:`check_number`, so
that every such error reads the same: the parameter, its value, the bound.
"""

from __future__ import annotations

import math
from numbers import Integral, Real
from typing import Any

__all__ = ["check_number"]


def check_number(
    name: str,
    value: Any,
    *,
    low: float = 0.0,
    inclusive: bool = False,
    integer: bool = False,
) -> Any:
    """``value`` if it is a finite number above ``low`` (or at it, ``inclusive``).

    Parameters
    ----------
    name : str
        The parameter, as its caller names it.
    value : object
        What was given; a bool is not a number here.
    low : float, default=0.0
    inclusive : bool, default=False
        Whether ``low`` itself is allowed.
    integer : bool, default=False
        Require an integer; the value is returned as an ``int``, otherwise
        as a ``float``.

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
    """
    kind = Integral if integer else Real
    ok = isinstance(value, kind) and not isinstance(value, bool)
    ok = ok and math.isfinite(value) and (value >= low if inclusive else value > low)
    if not ok:
        what = "an integer" if integer else "a finite number"
        raise ValueError(
            f"{name}={value!r} must be {what} {'>=' if inclusive else '>'} {low:g}."
        )
    return int(value) if integer else float(value)
