"""Parameter checks and the random draws of the simulated hardware."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from .._checks import check_number
from ._hardware import DeviceClock, JawGauge
from ._surgeon import TASKS

CLOCKS = ("board", "hx711", "polaris")


def _check_tasks(tasks: Any) -> tuple[str, ...]:
    if isinstance(tasks, str):
        tasks = (tasks,)
    tasks = tuple(tasks)
    unknown = [t for t in tasks if t not in TASKS]
    if not tasks or unknown:
        raise ValueError(
            f"tasks must be a non-empty selection of {TASKS!r}, got {tasks!r}."
        )
    if len(set(tasks)) != len(tasks):
        raise ValueError(f"tasks must not repeat a task, got {tasks!r}.")
    return tasks


def _clock_overrides(name: str, value: Mapping[str, float] | None) -> dict[str, float]:
    if value is None:
        return {}
    if not isinstance(value, Mapping):
        raise ValueError(
            f"{name} must be a mapping of device to value, e.g. {{'board': 25.0}}, got {value!r}."
        )
    unknown = sorted(set(value) - set(CLOCKS))
    if unknown:
        raise ValueError(
            f"{name} has unknown devices {unknown!r}; known: {list(CLOCKS)!r}."
        )
    out = {}
    for k, v in value.items():
        out[k] = check_number(f"{name}[{k!r}]", v, low=None)
    return out


def _draw_clocks(
    rng: np.random.Generator,
    rates: dict[str, float],
    offset: dict[str, float],
    drift: dict[str, float],
    latency: dict[str, float],
    jitter: dict[str, float],
) -> dict[str, DeviceClock]:
    # Draw every default, then apply overrides, so an override leaves the
    # other devices' draws unchanged.
    drawn = {
        "board": {
            "offset_s": rng.uniform(2.0, 30.0),
            "drift_ppm": rng.normal(0.0, 30.0),
            "latency_s": 0.003,
            "jitter_s": 4e-4,
        },
        "hx711": {
            "offset_s": rng.uniform(2.0, 30.0),
            "drift_ppm": float(np.clip(rng.normal(0.0, 2000.0), -5000.0, 5000.0)),
            "latency_s": 0.0,
            "jitter_s": 0.0,
        },
        "polaris": {
            "offset_s": rng.uniform(100.0, 10000.0),
            "drift_ppm": rng.normal(0.0, 20.0),
            "latency_s": 0.020,
            "jitter_s": 1.5e-3,
        },
    }
    out = {}
    for name in CLOCKS:
        p = drawn[name]
        for key, over in (
            ("offset_s", offset),
            ("drift_ppm", drift),
            ("latency_s", latency),
            ("jitter_s", jitter),
        ):
            if name in over:
                p[key] = over[name]
        for key in ("latency_s", "jitter_s"):
            check_number(f"{key}[{name!r}]", p[key], inclusive=True)
        if p["jitter_s"] > p["latency_s"] and name != "hx711":
            raise ValueError(
                f"jitter_s[{name!r}]={p['jitter_s']!r} exceeds latency_s[{name!r}]={p['latency_s']!r}; "
                "the receipt delay would often be negative. Raise the latency or lower the jitter."
            )
        out[name] = DeviceClock(
            name, rates[name], **{k: float(v) for k, v in p.items()}
        )
    return out


def _draw_gauge(rng: np.random.Generator) -> JawGauge:
    sign = 1.0 if rng.random() < 0.5 else -1.0
    return JawGauge(
        offset=float(rng.uniform(-300_000.0, 300_000.0)),
        gain=float(sign * rng.uniform(1800.0, 3500.0)),
        nonlinearity=float(rng.uniform(-0.08, 0.08)),
        noise_counts=float(rng.uniform(15.0, 40.0)),
    )
