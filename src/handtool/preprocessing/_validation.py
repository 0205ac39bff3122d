"""Input checks shared by the quaternion transformers."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray


def check_quaternion_blocks(
    X: NDArray[np.float64],
    *,
    block_names: Sequence[str] | None = None,
    norm_tolerance: float,
) -> NDArray[np.float64]:
    """Return X as (n, k, 4) unit quaternions, or raise a ValueError naming the block.

    ``X`` is already 2-D, finite float64 (``validate_data`` saw to that).
    """
    n, width = X.shape
    if width % 4:
        raise ValueError(
            f"X has {width} columns; quaternion input needs 4 columns (w, x, y, z) "
            "per sensor, so the column count must be a multiple of 4."
        )
    q = X.reshape(n, width // 4, 4)
    norms = np.sqrt(np.einsum("nki,nki->nk", q, q))
    bad = (norms < 1e-12) | (np.abs(norms - 1.0) > norm_tolerance)
    if bad.any():
        row, block = (int(v) for v in np.argwhere(bad)[0])
        name = block_names[block] if block_names is not None else f"quaternion {block}"
        cols = f"columns {4 * block}-{4 * block + 3}"
        value = q[row, block].tolist()
        if norms[row, block] < 1e-12:
            problem = "is a zero quaternion (a sensor that reports zeros gives no orientation)"
        else:
            problem = (
                f"has norm {norms[row, block]:.6g}, more than norm_tolerance="
                f"{norm_tolerance!r} from 1 (are the values scaled? BNO055 raw "
                "values are divided by 2**14, the legacy board format by 10000)"
            )
        raise ValueError(
            f"X[{row}], {name} ({cols}) = {value!r} {problem}. Pass unit "
            "quaternions (w, x, y, z), or raise norm_tolerance."
        )
    return q / norms[..., None]
