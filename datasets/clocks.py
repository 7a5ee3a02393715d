"""Receiver clocks for the simulator (log format v1.1): oscillator classes and their paths.

A receiver on its own clock has offset ``δ`` (s) from the base clock and rate error ``β``
(s/s) with ``dδ/dt = β + w``, ``dβ/dt = v`` (white noises of densities ``offset_density``
and ``drift_density``). :func:`simulate_clock` draws that process exactly at any sorted
times: between two times the state moves by ``Φ(dt)`` plus a Gaussian of covariance
``Q(dt) = [[q1·dt + q2·dt³/3, q2·dt²/2], [q2·dt²/2, q2·dt]]`` (the model of
``log-format-v1.md`` and of :mod:`rfgraph.factors.clock`), not by an Euler step, so the
estimator's transition is the simulator's. NumPy only: the simulator needs no GTSAM.

Oscillator classes (:data:`CLOCK_CLASSES`):

- ``tcxo``: a temperature-compensated crystal synced at the base before take-off: offset
  prior 20 ns, rate prior 50 ppb, densities 6e-10 s/√s and 1.2e-9 /√s (issue 21's goal).
- ``ocxo``: an oven-controlled crystal, synced the same way (so the same 20 ns offset prior:
  the sync, not the oscillator, sets it), warmed up and steered to 1 ppb; its short-term
  stability (Allan deviation ~1e-11 at 1 s, random-walk frequency ~1e-12 /√s) gives the
  densities 1e-11 s/√s and 1e-12 /√s. Over a 120 s flight its rate error moves it by ~0.1 µs
  instead of ~6 µs for the TCXO. It is also the stiff case of ``notes/clocks.md``: a chain of
  plain keyframe states at these densities needs the care the notes describe.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Any

import numpy as np

from rfgraph.errors import ConfigError

SYNC_MODES = ("none", "peers", "base")
"""ClockOffset syncs: none; between consecutive drones (scenario order); against the base."""


def _nonneg(where: str, value: Any) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise ConfigError(f"{where} must be a finite number, got {value!r}")
    if value < 0:
        raise ConfigError(f"{where} must be >= 0, got {value:g}")
    return float(value)


def _positive(where: str, value: Any) -> float:
    v = _nonneg(where, value)
    if v == 0.0:
        raise ConfigError(f"{where} must be > 0, got 0")
    return v


@dataclass(frozen=True)
class ClockSpec:
    """The receivers' own clocks in a scenario (every drone but ``reference_drone``).

    The true take-off state of each clock is drawn from its prior (mean 0, the sigmas here),
    and its Clock message at t = 0 states that prior. Defaults are the ``tcxo`` class.

    Attributes:
        offset_sigma_s: prior sigma of the offset at take-off, s. Default 20e-9.
        drift_sigma: prior sigma of the rate error at take-off, s/s. Default 50e-9.
        offset_density_s_per_sqrt_s: density of the offset's white noise, s/√s.
            Default 6e-10.
        drift_density_per_sqrt_s: density of the rate's white noise, 1/√s. Default 1.2e-9.
        reference_drone: a drone that keeps the base clock (no Clock message), or None
            (every drone free-running). Default None.
        sync: ClockOffset measurements, one of :data:`SYNC_MODES`. Default "none".
        sync_period_s: time between two syncs, s (the first at one period). Default 10.
        sync_sigma_s: noise of a sync, s. Default 2e-9.
    """

    offset_sigma_s: float = 20e-9
    drift_sigma: float = 50e-9
    offset_density_s_per_sqrt_s: float = 6e-10
    drift_density_per_sqrt_s: float = 1.2e-9
    reference_drone: str | None = None
    sync: str = "none"
    sync_period_s: float = 10.0
    sync_sigma_s: float = 2e-9

    def __post_init__(self) -> None:
        w = "ClockSpec"
        for name in (
            "offset_sigma_s",
            "drift_sigma",
            "offset_density_s_per_sqrt_s",
            "drift_density_per_sqrt_s",
        ):
            object.__setattr__(self, name, _nonneg(f"{w}.{name}", getattr(self, name)))
        ref = self.reference_drone
        if ref is not None and (not isinstance(ref, str) or not ref.strip()):
            raise ConfigError(f"{w}.reference_drone must be a drone id or None, got {ref!r}")
        if self.sync not in SYNC_MODES:
            raise ConfigError(f"{w}.sync must be one of {', '.join(SYNC_MODES)}; got {self.sync!r}")
        object.__setattr__(
            self, "sync_period_s", _positive(f"{w}.sync_period_s", self.sync_period_s)
        )
        object.__setattr__(self, "sync_sigma_s", _positive(f"{w}.sync_sigma_s", self.sync_sigma_s))


CLOCK_CLASSES: dict[str, ClockSpec | None] = {
    "none": None,
    "tcxo": ClockSpec(),
    "ocxo": ClockSpec(
        offset_sigma_s=20e-9,
        drift_sigma=1e-9,
        offset_density_s_per_sqrt_s=1e-11,
        drift_density_per_sqrt_s=1e-12,
    ),
}
"""Oscillator class name -> its ClockSpec (None: every receiver on the base clock, a v1 log)."""


def clock_class(name: str, **changes: Any) -> ClockSpec | None:
    """The ClockSpec of an oscillator class (``none``, ``tcxo``, ``ocxo``), optionally varied
    (``reference_drone="d0"``, ``sync="peers"``, ...).

    Raises:
        ConfigError: unknown class, changes to ``none``, or a bad value.
    """
    if name not in CLOCK_CLASSES:
        raise ConfigError(f"unknown clock class {name!r}; known: {', '.join(CLOCK_CLASSES)}")
    spec = CLOCK_CLASSES[name]
    if spec is None:
        if changes:
            raise ConfigError(f"clock class 'none' takes no options, got {sorted(changes)}")
        return None
    return replace(spec, **changes) if changes else spec


@dataclass(frozen=True, eq=False)
class ClockTrack:
    """One receiver clock's true path at the times it was drawn.

    Attributes:
        times_s: sorted distinct times, s (the first is the clock's start).
        offset_s: ``δ`` at those times, s.
        drift: ``β`` at those times, s/s.
    """

    times_s: np.ndarray
    offset_s: np.ndarray
    drift: np.ndarray

    def offset_at(self, t_s: np.ndarray | float) -> np.ndarray:
        """``δ`` (s) at times ``t_s``: exact at the drawn times; elsewhere the noise-free
        propagation ``δ_k + β_k (t − t_k)`` from the last drawn time before (the simulator
        only asks at drawn times).

        Raises:
            ConfigError: a time before the clock's start.
        """
        t = np.atleast_1d(np.asarray(t_s, dtype=float))
        if t.size and t.min() < self.times_s[0]:
            raise ConfigError(
                f"clock asked at {t.min():g} s, before its start at {self.times_s[0]:g} s"
            )
        k = np.searchsorted(self.times_s, t, side="right") - 1
        return self.offset_s[k] + self.drift[k] * (t - self.times_s[k])


def simulate_clock(spec: ClockSpec, rng: np.random.Generator, times_s: np.ndarray) -> ClockTrack:
    """Draw one clock's path exactly at ``times_s`` (any order, repeats allowed).

    The state at the first (earliest) time is drawn from the prior; each later one from the
    exact transition. Two standard normals are drawn for the prior and two per later distinct
    time, in time order, so the path is a function of (seed, times) only.

    Returns:
        The :class:`ClockTrack` at the sorted distinct times.
    """
    t = np.unique(np.asarray(times_s, dtype=float))
    if t.size == 0:
        raise ConfigError("simulate_clock needs at least one time")
    x0 = rng.standard_normal(2) * (spec.offset_sigma_s, spec.drift_sigma)
    z = rng.standard_normal((t.size - 1, 2))
    dt = np.diff(t)
    q1 = spec.offset_density_s_per_sqrt_s**2
    q2 = spec.drift_density_per_sqrt_s**2
    q11 = q1 * dt + q2 * dt**3 / 3.0
    q21 = q2 * dt**2 / 2.0
    det = q1 * q2 * dt**2 + q2 * q2 * dt**4 / 12.0  # closed form: no cancellation
    l11 = np.sqrt(q11)
    safe = np.where(l11 > 0.0, l11, 1.0)
    l21 = np.where(l11 > 0.0, q21 / safe, 0.0)
    l22 = np.where(l11 > 0.0, np.sqrt(det / np.where(q11 > 0, q11, 1.0)), np.sqrt(q2 * dt))
    w = l11 * z[:, 0]
    v = l21 * z[:, 0] + l22 * z[:, 1]
    drift = x0[1] + np.concatenate([[0.0], np.cumsum(v)])
    offset = x0[0] + np.concatenate([[0.0], np.cumsum(drift[:-1] * dt + w)])
    return ClockTrack(times_s=t, offset_s=offset, drift=drift)
