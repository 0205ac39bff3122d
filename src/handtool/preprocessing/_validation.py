"""Input checks shared by the quaternion transformers."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ..rotations import check_quaternions


def check_quaternion_blocks(
    X: NDArray[np.float64],
    *,
    block_names: Sequence[str] | None = None,
    norm_tolerance: float,
) -> NDArray[np.float64]:
    """X as (n, k, 4) unit quaternions, checked by :func:`~handtool.rotations.check_quaternions`.

    ``X`` is already 2-D, finite float64 (``validate_data`` saw to that); an
    error names the row, the block (``block_names``, else its number) and
    its columns.
    """
    n, width = X.shape
    if width % 4:
        raise ValueError(
            f"X has {width} columns; quaternion input needs 4 columns (w, x, y, z) "
            "per sensor, so the column count must be a multiple of 4."
        )
    k = width // 4
    labels = (
        list(block_names)
        if block_names is not None
        else [f"quaternion {b}" for b in range(k)]
    )
    return check_quaternions(
        X.reshape(n, k, 4), norm_tolerance=norm_tolerance, name="X", labels=labels
    )
