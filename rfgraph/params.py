"""Parameters: one frozen dataclass per component, nested into :class:`SmootherParams`.

Every default is documented where it is declared. TOML is read only by the CLI, through
:func:`params_from_dict`, which rejects unknown keys with a one-line :class:`ConfigError`.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Literal, TypeVar

from rfgraph.errors import ConfigError

RobustKernel = Literal["huber", "cauchy", "tukey", "none"]


@dataclass(frozen=True)
class OdometryParams:
    """Odometry increment noise used when a message carries no sigmas (ROS 2 odometry, or a
    v1 message without them).

    The default is a random walk: sigma = density * sqrt(dt), floored, so that it does not
    depend on the odometry rate.
    """

    position_density_m_per_sqrt_s: float = 0.05
    """Default position increment noise density (m/sqrt(s)); 0.05 is ordinary VIO drift."""
    rotation_density_rad_per_sqrt_s: float = 0.005
    """Default rotation increment noise density (rad/sqrt(s))."""
    min_sigma_position_m: float = 1e-4
    """Floor of any position increment sigma (m), so zero-length increments stay regular."""
    min_sigma_rotation_rad: float = 1e-5
    """Floor of any rotation increment sigma (rad)."""


@dataclass(frozen=True)
class AttachParams:
    """How measurements are attached to the trajectories by stamp."""

    snap_tolerance_s: float = 1e-3
    """A measurement within this of a keyframe uses that keyframe (1 ms: 2 cm at 20 m/s);
    otherwise a keyframe is inserted at its stamp by splitting the odometry increment."""


@dataclass(frozen=True)
class InitParams:
    """Automatic initialisation of unknown emitters (never from ground truth)."""

    min_tdoa: int = 12
    """Fewest TDOA measurements of an emitter before it is placed."""
    min_ranges: int = 6
    """Fewest emitter ranges before a range-only emitter is placed."""
    max_sigma_m: float = 200.0
    """An initial placement whose linearised position sigma exceeds this waits for more data."""
    search_radius_m: float = 2000.0
    """Radius around the receivers' centroid over which multi-start placement searches."""
    grid_points: int = 5
    """Starts per horizontal axis of the multi-start grid (grid_points**2 x 3 heights)."""
    ambiguity_ratio: float = 2.0
    """Two placements whose costs differ by less than this factor are ambiguous (mirror
    solutions): the emitter waits for more data, or the better one is taken at the end."""
    first_horizon_s: float = 10.0
    """The first solve window after the first odometry (s); windows then double."""


@dataclass(frozen=True)
class RobustParams:
    """Outlier handling: a robust kernel plus a residual gate."""

    kernel: RobustKernel = "huber"
    """Robust kernel on TDOA and range factors; "none" disables it."""
    kernel_k: float | None = None
    """Kernel threshold in sigmas (None: the kernel's usual 95%-efficiency value)."""
    gate_sigmas: float = 5.0
    """A measurement whose whitened residual exceeds this after a solve is rejected."""
    gate_rounds: int = 3
    """Rejection / re-solve rounds at most."""
    replace_rejected_fraction: float = 0.3
    """An emitter with more than this fraction of its measurements rejected is placed again
    from all of them (it is likely in a wrong minimum, not surrounded by outliers)."""

    def __post_init__(self) -> None:
        if self.kernel not in ("huber", "cauchy", "tukey", "none"):
            raise ConfigError(
                f"robust kernel must be huber, cauchy, tukey or none, got {self.kernel!r}"
            )
        if self.kernel_k is not None and not self.kernel_k > 0:
            raise ConfigError(f"robust kernel_k must be positive, got {self.kernel_k}")


@dataclass(frozen=True)
class SolverParams:
    """Python-driven Levenberg-Marquardt (linear in the graph size; see solver.py)."""

    max_iterations: int = 100
    relative_tolerance: float = 1e-7
    """Stop when the relative decrease of the error falls below this."""
    window_relative_tolerance: float = 1e-3
    """The same for the intermediate (growing-horizon) solves, which only need to remove
    the drift before the next window; the final solve uses ``relative_tolerance``."""
    absolute_tolerance: float = 1e-9
    lambda_initial: float = 1e-4
    lambda_factor: float = 10.0
    lambda_max: float = 1e10


@dataclass(frozen=True)
class SmootherParams:
    """Everything the batch smoother and the online estimator are configured with."""

    odometry: OdometryParams = field(default_factory=OdometryParams)
    attach: AttachParams = field(default_factory=AttachParams)
    init: InitParams = field(default_factory=InitParams)
    robust: RobustParams = field(default_factory=RobustParams)
    solver: SolverParams = field(default_factory=SolverParams)
    covariances: bool = True
    """Compute marginal covariances of emitters and poses."""
    max_emitter_sigma_m: float = 1e4
    """An emitter whose marginal sigma exceeds this (m) is reported unobservable."""


T = TypeVar("T")


def params_from_dict(cls: type[T], data: dict[str, Any], where: str = "config") -> T:
    """Build a (nested) parameter dataclass from a plain dict, e.g. a parsed TOML file.

    Raises:
        ConfigError: on an unknown key or a value of the wrong type.
    """
    if not isinstance(data, dict):
        raise ConfigError(f"{where}: expected a table, got {data!r}")
    fields = {f.name: f for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        if name not in fields:
            raise ConfigError(f"{where}: unknown key {name!r} (known: {', '.join(fields)})")
        default = getattr(cls(), name)
        if dataclasses.is_dataclass(default):
            kwargs[name] = params_from_dict(type(default), value, f"{where}.{name}")
            continue
        if isinstance(default, bool) != isinstance(value, bool) or (
            isinstance(default, int | float) and not isinstance(value, int | float)
        ):
            raise ConfigError(f"{where}.{name}: expected {type(default).__name__}, got {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{where}.{name}: must be finite, got {value!r}")
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None
