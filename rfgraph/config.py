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

RobustKernel = Literal["huber", "cauchy", "tukey"]
"""A robust kernel's name: the one type of it (``rfgraph.factors`` takes it too, None there
meaning no kernel; a TOML file has no null, so the configuration spells that "none")."""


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
    max_sigma_position_m: float = 100.0
    """Ceiling of any position increment sigma (m), with a counted warning. A log may say
    "nothing known" with a huge sigma (wheel odometry with z at 1e6 m); taken as is, the
    trajectory falls apart into pieces nothing ties together, and the solve is numerically
    indeterminate. 100 m per increment still carries no information that matters."""
    max_sigma_rotation_rad: float = 1.0
    """Ceiling of any rotation increment sigma (rad), with a counted warning: beyond ~1 rad
    a Gaussian on the rotation tangent space no longer describes anything (it wraps at pi)."""
    sigma_velocity_m_s: float = 0.1
    """Velocity sigma (m/s, per body axis) of an Odometry message whose velocity comes without
    one (log format v1.2; a ROS 2 twist without covariance). Used by FDOA only."""

    def __post_init__(self) -> None:
        for lo, hi, what in (
            (self.min_sigma_position_m, self.max_sigma_position_m, "position"),
            (self.min_sigma_rotation_rad, self.max_sigma_rotation_rad, "rotation"),
        ):
            if not 0.0 < lo <= hi:
                raise ConfigError(
                    f"odometry {what} sigmas need 0 < min <= max, got min {lo}, max {hi}"
                )
        v = self.sigma_velocity_m_s
        if isinstance(v, bool) or not isinstance(v, int | float) or not 0.0 < v < math.inf:
            raise ConfigError(f"odometry sigma_velocity_m_s must be positive, got {v!r}")


@dataclass(frozen=True)
class AttachParams:
    """How measurements are attached to the trajectories by stamp."""

    snap_tolerance_s: float = 1e-3
    """Odometry messages closer than this share one sample (1 ms: 2 cm at 20 m/s). With
    ``keyframe_s = 0``, a measurement within this of a keyframe uses that keyframe, otherwise a
    keyframe is inserted at its stamp by splitting the odometry increment."""
    min_measurement_sigma_m: float = 1e-4
    """Floor of a TDOA (as c x sigma), range or altitude sigma (m), with a counted warning.
    0.1 mm (0.3 ps of TDOA) is far below any radio; an absurdly small sigma in a log (1e-20 s)
    would outweigh the whole flight and make the solve numerically indeterminate."""
    keyframe_s: float = 1.0
    """Sparse keyframes at least this far apart (s): a pose variable per drone only every
    keyframe_s of odometry, a measurement between two put on the nearest through the
    odometry (see :mod:`rfgraph.graph.keyframes`); 0 makes every Odometry message a keyframe."""

    def __post_init__(self) -> None:
        if not (self.keyframe_s >= 0.0 and math.isfinite(self.keyframe_s)):
            raise ConfigError(f"attach keyframe_s must be >= 0 s, got {self.keyframe_s}")
        if not self.min_measurement_sigma_m > 0.0:
            raise ConfigError(
                f"attach min_measurement_sigma_m must be positive, got "
                f"{self.min_measurement_sigma_m}"
            )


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

    kernel: RobustKernel | Literal["none"] = "huber"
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
    """Levenberg-Marquardt: Python-driven when the graph has Python factors, GTSAM's C++ one
    otherwise; same rule either way (linear in the graph size; see solver.py)."""

    max_iterations: int = 100
    """Iterations of one solve at most; a solve that reaches it reports "max_iterations"."""
    relative_tolerance: float = 1e-7
    """Stop when the relative decrease of the error falls below this."""
    window_relative_tolerance: float = 1e-3
    """The same for the intermediate (growing-horizon) solves, which only need to remove
    the drift before the next window; the final solve uses ``relative_tolerance``."""
    absolute_tolerance: float = 1e-9
    """Stop when an iteration lowers the error by less than this (absolute)."""
    lambda_initial: float = 1e-4
    """Initial Levenberg-Marquardt damping (lambda * I added to the normal equations)."""
    lambda_factor: float = 10.0
    """Damping is divided by this after an accepted step, multiplied after a rejected one."""
    lambda_max: float = 1e10
    """Largest damping tried: when no step up to it lowers the error, the solve stops there
    (at a minimum up to numerical precision)."""


@dataclass(frozen=True)
class OnlineParams:
    """Online-only settings; the rest comes from :class:`SmootherParams`."""

    reorder_window_s: float = 0.5
    """Records are processed once the newest stamp is this far past them (s)."""
    place_interval_s: float = 2.0
    """How often (stamp time, s) an unplaced emitter is tried again."""
    gate_sigmas: float = 8.0
    """A TDOA/range whose innovation (residual at the current estimate, over the square
    root of its predicted variance: the measurement's plus the emitter's, projected) exceeds
    this many sigmas is rejected. Held measurements are gated the same way when their
    emitter is placed."""
    pose_relinearize_threshold: tuple[float, float] = (0.05, 1.0)
    """A pose is relinearised when its update exceeds (rotation rad, translation m)."""
    emitter_relinearize_threshold_m: float = 3.0
    """An emitter is relinearised when it moved more than this (m). Every TDOA of an emitter
    touches it, so relinearising it relinearises the whole window (an iSAM2 batch step, the
    costliest update there is); 3 m at hundreds of metres changes the linearisation by far
    less than the noise (the comparison with 1 m is in docs/decisions.md)."""
    lag_s: float = 15.0
    """Fixed lag of the smoother (s): poses older than this are marginalised, which keeps
    the cost of an update flat however long the flight; emitters are never marginalised.
    A marginalised pose keeps the estimate it had then (the batch smoother revisits all), and
    a measurement on it, arriving later than this, is dropped and counted. A longer lag buys
    no accuracy on the flights measured, and the window is what every update back-substitutes
    (docs/decisions.md)."""
    settle_s: float = 60.0
    """An emitter counts as unsettled for this long after its placement (stamp time, s); the
    lag is held open from its first measurement on meanwhile, so that its factors are not
    marginalised at a linearisation that may still be wrong."""
    max_hold_s: float = 120.0
    """While an emitter is unsettled the lag grows, up to ``lag_s + max_hold_s`` (s)."""
    marginalise_every_s: float = 10.0
    """Poses leave the window in chunks of this many seconds of flight (s)."""
    relinearize_skip: int = 10
    """The estimator relinearises every this many updates (and at each insertion of a placed
    emitter), never on an update that marginalises unless it has waited this long again."""
    factorization: str = "AUTO"
    """iSAM2 factorisation: "CHOLESKY", "QR", or "AUTO" (Cholesky, unless a drone has no
    PosePrior at the first update: QR, which solves a pose known to 1 km next to odometry
    known to 1 cm, where Cholesky finds the system indeterminate)."""
    confirm_sigmas: float = 1.0
    """Two consecutive placement attempts must agree within this many sigmas (of the
    placement fit) before an emitter enters the graph."""
    recheck_every_s: float = 20.0
    """While an emitter is unsettled, its measurements are fitted again this often (stamp
    time, s; 0 turns it off): an early placement can sit in a flat valley of the cost."""
    recheck_sigmas: float = 3.0
    """A re-fit more than this many of its sigmas from the estimate, at a lower cost, moves
    the emitter there."""
    iterations_after_placement: int = 3
    """With ``relinearize_skip`` 1 only: extra iSAM2 iterations right after an emitter is
    placed (one step per update is not enough to pull a fresh placement tens of metres to its
    place). With a longer skip the insertion itself relinearises, and an iSAM2 step without
    new factors that does not relinearise changes nothing."""
    max_insert_wait_s: float = 10.0
    """A confirmed placement enters the graph at the next relinearisation, but after at most
    this long (stamp time, s; 0: at the next update): either is an iSAM2 batch step over the
    whole window, and together they cost about one."""
    replace_window: int = 20
    """How many of an emitter's latest gated measurements ``replace_fraction`` looks at."""
    replace_fraction: float = 0.5
    """An emitter whose last ``replace_window`` gated measurements were rejected at least
    this often is re-initialised from all of its measurements."""
    max_placements_per_update: int = 1
    """Placement attempts per update (the emitter tried longest ago goes first), which
    bounds the latency an update can have."""
    covariance_every: int = 1
    """Compute emitter covariances every n-th update (1: every update)."""
    adapt_noise: bool = False
    """Adapt a sigma scale per TDOA pair and range link from the estimator's own
    innovations, applied to the records that come next
    (:mod:`rfgraph.estimation.online.noise_adapt`). Off by default."""
    adapt_half_life: float = 300.0
    """With ``adapt_noise``: the samples' weight halves after this many newer ones."""
    adapt_min_samples: int = 100
    """With ``adapt_noise``: a group's scale is applied once it has this many samples."""
    adapt_min_share: float = 0.8
    """With ``adapt_noise``: an innovation is a sample only when the measurement's own
    variance is at least this share of the innovation's (a settled emitter)."""

    def __post_init__(self) -> None:
        if not (self.adapt_half_life > 0.0 and self.adapt_min_samples >= 1):
            raise ConfigError(
                "online adapt_half_life must be positive and adapt_min_samples >= 1, got "
                f"{self.adapt_half_life}, {self.adapt_min_samples}"
            )
        if not 0.0 <= self.adapt_min_share <= 1.0:
            raise ConfigError(
                f"online adapt_min_share must be in [0, 1], got {self.adapt_min_share}"
            )
        if not 0.0 < self.lag_s:
            raise ConfigError(f"online lag_s must be positive, got {self.lag_s}")
        if not 0.0 <= self.marginalise_every_s < self.lag_s:
            raise ConfigError(
                f"online marginalise_every_s must be in [0, lag_s = {self.lag_s}), "
                f"got {self.marginalise_every_s}"
            )
        if not self.max_insert_wait_s >= 0.0:
            raise ConfigError(
                f"online max_insert_wait_s must be >= 0, got {self.max_insert_wait_s}"
            )
        if self.recheck_sigmas <= 0.0:
            raise ConfigError(f"online recheck_sigmas must be positive, got {self.recheck_sigmas}")
        if self.factorization not in ("AUTO", "CHOLESKY", "QR"):
            raise ConfigError(
                'online factorization must be "AUTO", "CHOLESKY" or "QR", '
                f"got {self.factorization!r}"
            )


@dataclass(frozen=True)
class RosParams:
    """How ROS 2 odometry topics are read (``[ros]`` in a TOML file); see the ROS 2 section
    of ``docs/log-format.md`` for how a drone id is found without a mapping."""

    topic_drone: dict[str, str] = field(default_factory=dict)
    """Topic -> drone id, for odometry topics whose drone neither a namespace (``/d0/odom``)
    nor a frame prefix (``d0/base_link``) names, e.g. ``{ "/uav/odom" = "d0" }``. A mapped
    topic takes this id whatever its messages say."""

    def __post_init__(self) -> None:
        if not isinstance(self.topic_drone, dict):
            raise ConfigError(f"ros topic_drone must be a table, got {self.topic_drone!r}")
        for topic, drone in self.topic_drone.items():
            if not (isinstance(topic, str) and topic.strip("/")):
                raise ConfigError(f"ros topic_drone: {topic!r} is not a topic name")
            if not (isinstance(drone, str) and drone.strip()):
                raise ConfigError(
                    f"ros topic_drone: the drone id of {topic} must be a non-empty string, "
                    f"got {drone!r}"
                )


CALIBRATION_FAMILIES = ("odometry", "tdoa", "range", "peer_range", "altitude")
"""Measurement families the noise calibration can scale (``[calibrate] groups``)."""


@dataclass(frozen=True)
class CalibrateParams:
    """Noise self-calibration of the batch smoother (``[calibrate]``;
    :mod:`rfgraph.estimation.calibration`): one sigma scale per measurement group."""

    enabled: bool = False
    """Estimate the scales (``rfgraph solve --calibrate``). Off by default: the benchmark
    (benchmarks/calibration.py) has not shown that it never hurts."""
    groups: tuple[str, ...] = CALIBRATION_FAMILIES
    """Families whose groups get a scale: odometry (translation and rotation per drone),
    tdoa (per receiver pair), range (per drone-emitter link), peer_range (per drone pair),
    altitude (per drone); the others keep their stated sigmas."""
    prior_dof: float = 2.0
    """Strength of the prior on each variance scale (scaled inverse chi-square centred on the
    stated sigma), in pseudo-degrees of freedom (as many squared residuals of exactly the
    stated sigma): a group needs a redundancy well above this before its data move it far
    from the stated sigma. 10 held odometry stated 5x too loose at 0.6 of it (docs/decisions.md)."""
    min_redundancy: float = 1.0
    """A group whose redundancy (sum of 1 - hat diagonal over its rows) is below this is
    frozen at its stated sigma: its residuals say nothing about its noise."""
    rounds: int = 1
    """Re-solves of the batch with scaled sigmas at most (each one a full smooth); a later
    round re-solves only when a scale moved by more than 5 % and twice its uncertainty. One
    round met the benchmark's accuracy goals at a lower cost than two (docs/decisions.md)."""
    iterations: int = 12
    """Variance-component iterations per round at most (each one a dense factorisation)."""
    tolerance: float = 0.01
    """Convergence: no variance scale moves by more than this (relative)."""
    max_variables: int = 6000
    """The exact redundancy needs the inverse normal matrix on the rows' pattern: banded
    (poses in reverse Cuthill-McKee order) when the graph allows, else dense, whose cost
    grows with the cube of the variables; a graph that needs the dense one and has more
    variables than this is not calibrated (with the reason)."""
    scales: dict[str, float] = field(default_factory=dict)
    """Sigma factors applied to the stated sigmas of every solve (batch and online): group
    name (``"tdoa/d0-d1"``) or family prefix (``"tdoa"``, ``"odometry_translation"``) ->
    factor. ``rfgraph solve --calibrate --write-noise noise.toml`` writes them."""

    def __post_init__(self) -> None:
        groups = self.groups
        if isinstance(groups, str) or not all(isinstance(g, str) for g in groups):
            raise ConfigError(f"calibrate groups must be a list of names, got {groups!r}")
        unknown = sorted(set(groups) - set(CALIBRATION_FAMILIES))
        if unknown:
            raise ConfigError(
                f"calibrate groups: unknown {', '.join(unknown)} "
                f"(known: {', '.join(CALIBRATION_FAMILIES)})"
            )
        object.__setattr__(self, "groups", tuple(groups))
        if not self.prior_dof >= 0.0:
            raise ConfigError(f"calibrate prior_dof must be >= 0, got {self.prior_dof}")
        if not self.min_redundancy >= 0.0:
            raise ConfigError(f"calibrate min_redundancy must be >= 0, got {self.min_redundancy}")
        for name in ("rounds", "iterations", "max_variables"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"calibrate {name} must be >= 1, got {getattr(self, name)}")
        if not self.tolerance > 0.0:
            raise ConfigError(f"calibrate tolerance must be positive, got {self.tolerance}")
        if not isinstance(self.scales, dict):
            raise ConfigError(f"calibrate scales must be a table, got {self.scales!r}")
        for key, value in self.scales.items():
            if (
                isinstance(value, bool)
                or not isinstance(value, int | float)
                or not (math.isfinite(value) and value > 0.0)
            ):
                raise ConfigError(
                    f"calibrate scales: {key} must be a positive number, got {value!r}"
                )
            if not isinstance(key, str) or key.split("/", 1)[0] not in _SCALE_PREFIXES:
                raise ConfigError(
                    f"calibrate scales: {key!r} names no group "
                    f"(a prefix of {', '.join(_SCALE_PREFIXES)}, e.g. tdoa/d0-d1)"
                )


_SCALE_PREFIXES = (
    "odometry_translation",
    "odometry_rotation",
    "tdoa",
    "range",
    "peer_range",
    "altitude",
)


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
    posterior_check: bool = True
    """Look at each emitter's posterior beyond the Laplace approximation
    (rfgraph.estimation.posterior):
    a height valley or a mirror in the team's plane widens the reported covariance, and the
    batch moves an emitter to a mode that fits clearly better. It costs a few milliseconds per
    emitter, tens for one whose posterior is sampled."""
    max_emitter_sigma_m: float = 1e4
    """An emitter whose marginal sigma exceeds this (m) is reported unobservable."""
    online: OnlineParams = field(default_factory=OnlineParams)
    """Settings only the online estimator uses (``[online]`` in a TOML file)."""
    calibrate: CalibrateParams = field(default_factory=CalibrateParams)
    """Noise self-calibration of the batch smoother (``[calibrate]``)."""
    ros: RosParams = field(default_factory=RosParams)
    """How ROS 2 odometry is read (``[ros]``): only the reader uses it (``open_log(path,
    ros=params.ros)``)."""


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
        if (
            isinstance(default, bool) != isinstance(value, bool)
            or (isinstance(default, int | float) and not isinstance(value, int | float))
            or (isinstance(default, str) and not isinstance(value, str))
        ):
            raise ConfigError(f"{where}.{name}: expected {type(default).__name__}, got {value!r}")
        if isinstance(value, float) and not math.isfinite(value):
            raise ConfigError(f"{where}.{name}: must be finite, got {value!r}")
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{where}: {exc}") from None
