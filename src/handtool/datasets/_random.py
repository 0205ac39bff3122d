"""random_state handling: one Generator, split into independent children."""

from __future__ import annotations

from numbers import Integral
from typing import Any

import numpy as np


def as_generator(random_state: Any) -> np.random.Generator:
    """A numpy Generator from ``None``, an int, a Generator or a RandomState.

    A Generator is used as is (and advanced); a legacy RandomState seeds a
    new Generator from one draw, as sklearn's ``check_random_state`` users
    expect.
    """
    if random_state is None or isinstance(random_state, Integral):
        if random_state is not None and int(random_state) < 0:
            raise ValueError(
                f"random_state must be a non-negative int, a numpy Generator or "
                f"None, got {random_state!r}."
            )
        return np.random.default_rng(
            None if random_state is None else int(random_state)
        )
    if isinstance(random_state, np.random.Generator):
        return random_state
    if isinstance(random_state, np.random.RandomState):
        return np.random.default_rng(int(random_state.randint(0, 2**31 - 1)))
    raise ValueError(
        f"random_state must be None, an int, a numpy Generator or a RandomState, "
        f"got {random_state!r}."
    )


def children(
    rng: np.random.Generator, names: tuple[str, ...]
) -> dict[str, np.random.Generator]:
    """Independent child generators by name, so one part of the simulation
    can change (say, the HX711 rate) without reshuffling every other part."""
    return dict(zip(names, rng.spawn(len(names)), strict=True))
