"""Receiver clocks (log format v1.1): the clock state, its motion, its priors, its measurements.

State. A free-running receiver's clock is a ``Vector2`` ``x = [c·δ, c·β] / U`` per keyframe:
its offset from the base clock and its rate error in units of ``U`` = :data:`STATE_UNIT_M`
metres (and m/s) of light travel, ``c`` = :data:`rfgraph.model.SPEED_OF_LIGHT_M_S`. Light
travel, not seconds, because the TDOA residuals are in metres: in seconds the clock columns of
the Jacobian would be 3e8 times larger than the pose columns, and stiff chains then defeat the
solver (``notes/clocks.md``). Metres because they balance the poses' information: in
kilometres the clocks' relative rates, known to a mm/s, had an information 1e6 times the
poses' and GTSAM's elimination found the systems indeterminate (it compares the last pivots of a
clique, not an absolute threshold). Every function here takes and gives metres; the unit
matters only for the state values themselves.

Reading a clock. ``δ`` at a measurement's stamp ``t`` comes from a keyframe state at ``t_k``
through the rate: ``c·δ(t) = U·(x[0] + x[1]·(t − t_k))``. Every factor here takes a receiver's
clock as a sequence of :data:`ClockRead` ``(key, dt_s)`` whose readings are summed: one read
``(x_k, t − t_k)`` for the plain state chain, two for the anchored form the notes recommend
for stiff clocks (take-off state ``x0`` read at ``t − t0`` plus accumulated noise ``w_k`` read
at ``t − t_k``), none for a receiver on the base clock (``δ = 0``).

Factors (residuals in metres):

- :func:`clock_transition_factor`: ``x_{k+1} − Φ(dt)·x_k`` (2 rows) with noise ``Q(dt)``;
  GTSAM's linear factor (C++).
- :func:`clock_prior_factor`: ``x − x_prior`` (a null sigma: no information on that row);
  GTSAM's ``PriorFactorVector`` (C++).
- :func:`clock_offset_factor`: ``c·δ_drone(t) − c·δ_peer(t) − c·offset``; linear (C++ up
  to three clock states, Python with four).
- :func:`tdoa_clock_factor`: ``|e − p_a| − |e − p_b| + c·δ_a(t) − c·δ_b(t) − c·tdoa``;
  a Python ``CustomFactor`` (nothing in GTSAM has this model).

The transition and the offset are linear in the states, so a whitened ``JacobianFactor``
held by a ``LinearContainerFactor`` linearised at zero is the model itself, not an
approximation of it: GTSAM re-linearises it by shifting its right-hand side, exactly.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TypeAlias

import gtsam
import numpy as np

from rfgraph.errors import RecordError
from rfgraph.factors._checks import distinct_keys, finite
from rfgraph.factors.antenna import Matrix4, Vec3, as_point, as_rows, lever_arms, range_terms
from rfgraph.factors.noise import RobustKernel, noise_model
from rfgraph.model import SPEED_OF_LIGHT_M_S, Clock

ClockRead: TypeAlias = tuple[int, float]
"""``(key of a clock state, dt_s)``: that state read ``dt_s`` seconds after its own stamp."""

StateLike: TypeAlias = Sequence[float] | np.ndarray
"""Two numbers: a state value, or ``[c·δ, c·β]`` in metres."""

ClockReads: TypeAlias = Sequence[ClockRead]
"""A receiver's clock at one stamp: the sum of these reads (empty: the base clock)."""

STATE_UNIT_M = 1.0
"""The unit of a clock state's components: metres (and m/s) of light travel (see the module
docstring for why not kilometres)."""

MEAN_HOLD_SIGMA_M = 1.0
"""Default sigma (m, m/s) of the gauge's hold on the mean of free clocks
(:func:`clock_mean_factor`). The hold should be about as tight as the data hold the
differences: GTSAM's elimination compares the last pivots of a clique, and a hold a million
times stiffer (1 mm against 1-ppm clocks known from priors) or looser (1 m against noise-free
syncs) than the differences made it report the system indeterminate. The assembler uses the
log's median TDOA sigma (:mod:`rfgraph.graph.clocks`)."""

KNOWN_SIGMA_M = 1e-3
"""Sigma (m) given to a prior the log says is known exactly (a sigma of 0): a millimetre of
light travel is 3 ps, a thousandth of a TDOA's noise, yet keeps the information finite."""


# ----------------------------------------------------------------------------- the model


def clock_offset_m(x: StateLike, dt_s: float) -> float:
    """``c·δ`` (m) ``dt_s`` after the stamp of the state ``x`` (in :data:`STATE_UNIT_M`)."""
    return STATE_UNIT_M * (float(x[0]) + float(x[1]) * dt_s)


def state_of_m(x_m: StateLike) -> np.ndarray:
    """The state value of ``[c·δ, c·β]`` given in metres and m/s."""
    return np.asarray(x_m, dtype=float) / STATE_UNIT_M


def state_m(x: StateLike) -> np.ndarray:
    """``[c·δ, c·β]`` (m, m/s) of a state value."""
    return np.asarray(x, dtype=float) * STATE_UNIT_M


def transition_matrix(dt_s: float) -> np.ndarray:
    """``Φ(dt) = [[1, dt], [0, 1]]``: the offset moves at the rate, the rate stays."""
    return np.array([[1.0, dt_s], [0.0, 1.0]])


def process_noise_m2(
    dt_s: float, offset_density_m_per_sqrt_s: float, drift_density_m_per_s_per_sqrt_s: float
) -> np.ndarray:
    """The exact covariance (m², m²/s, m²/s²) the two random walks add over ``dt_s``.

    ``[[q1·dt + q2·dt³/3, q2·dt²/2], [q2·dt²/2, q2·dt]]`` with ``q1``, ``q2`` the squared
    densities (log-format-v1.md, version 1.1), here in metres of light travel.
    """
    q1 = offset_density_m_per_sqrt_s**2
    q2 = drift_density_m_per_s_per_sqrt_s**2
    dt = dt_s
    return np.array([[q1 * dt + q2 * dt**3 / 3.0, q2 * dt**2 / 2.0], [q2 * dt**2 / 2.0, q2 * dt]])


def transition_whitener(
    dt_s: float, offset_density_m_per_sqrt_s: float, drift_density_m_per_s_per_sqrt_s: float
) -> np.ndarray:
    """``W = L⁻¹`` with ``L Lᵀ = Q(dt)``: ``W (x_{k+1} − Φ x_k)`` has unit covariance.

    Written out rather than through ``np.linalg.cholesky``: the Schur complement
    ``Q22 − Q12²/Q11`` is taken from the closed-form determinant ``q1·q2·dt² + q2²·dt⁴/12``,
    which has no cancellation even when the chain is stiff.

    Raises:
        RecordError: ``dt_s`` is not positive, or a density is zero or negative (the process
            noise is then singular: the two states are tied exactly in some direction, which a
            finite-information factor cannot say; use one key for dt = 0).
    """
    where = "clock transition"
    dt = finite("dt_s", dt_s, where)
    s1 = finite("offset_density", offset_density_m_per_sqrt_s, where)
    s2 = finite("drift_density", drift_density_m_per_s_per_sqrt_s, where)
    if dt <= 0.0:
        raise RecordError(
            f"{where}: dt_s must be positive, got {dt:g} (states at one stamp are one state: "
            "use one key)"
        )
    if s1 <= 0.0 or s2 <= 0.0:
        raise RecordError(
            f"{where}: both densities must be positive, got {s1:g} m/√s and {s2:g} m/s/√s "
            "(a zero density makes the process noise singular: model such a clock as its "
            "take-off state read through Φ, without a chain)"
        )
    q1, q2 = s1 * s1, s2 * s2
    q11 = q1 * dt + q2 * dt**3 / 3.0
    l11 = math.sqrt(q11)
    l21 = q2 * dt**2 / 2.0 / l11
    l22 = math.sqrt((q1 * q2 * dt**2 + q2 * q2 * dt**4 / 12.0) / q11)
    return np.array([[1.0 / l11, 0.0], [-l21 / (l11 * l22), 1.0 / l22]])


def clock_transition_residual(
    x_from_m: Sequence[float], x_to_m: Sequence[float], dt_s: float
) -> np.ndarray:
    """``x_to − Φ(dt)·x_from`` (2,), metres and m/s (unwhitened)."""
    return np.asarray(x_to_m, dtype=float) - transition_matrix(dt_s) @ np.asarray(x_from_m)


def clock_state_prior_m(record: Clock) -> tuple[np.ndarray, list[float | None]]:
    """A Clock record's prior in the state's units: mean ``[c·offset, c·drift]`` and sigmas
    ``[c·offset_sigma, c·drift_sigma]`` (m, m/s), ``None`` where the log says nothing."""
    c = SPEED_OF_LIGHT_M_S
    mean = np.array([c * record.offset_s, c * record.drift])
    sig = [None if s is None else c * s for s in (record.offset_sigma_s, record.drift_sigma)]
    return mean, sig


def clock_densities_m(record: Clock) -> tuple[float, float]:
    """A Clock record's densities in the state's units: m/√s and m/s/√s."""
    c = SPEED_OF_LIGHT_M_S
    return c * record.offset_density_s_per_sqrt_s, c * record.drift_density_per_sqrt_s


# ------------------------------------------------------------------------- linear factors


def _zero_point(keys: Sequence[int]) -> gtsam.Values:
    point = gtsam.Values()
    for k in keys:
        point.insert(k, np.zeros(2))
    return point


def _linear_factor(
    blocks: Sequence[tuple[int, np.ndarray]], b: np.ndarray
) -> gtsam.NonlinearFactor:
    """The exact factor ``Σ A_j x_j − b`` (already whitened) on Vector2 states, with ``A_j``
    given per metre of state (scaled here to the state's unit).

    GTSAM's Python constructors of a ``JacobianFactor`` take at most three keys; a ClockOffset
    between two receivers read in the anchored form has four, and becomes a Python factor
    with the same constant Jacobians (rare: one per sync).
    """
    blocks = [(k, a * STATE_UNIT_M) for k, a in blocks]
    keys = [k for k, _ in blocks]
    unit = gtsam.noiseModel.Unit.Create(b.size)
    if len(blocks) <= 3:
        args: list[object] = []
        for k, a in blocks:
            args.extend([k, a])
        jf = gtsam.JacobianFactor(*args, b, unit)  # type: ignore[call-overload]
        return gtsam.LinearContainerFactor(jf, _zero_point(keys))
    mats = [a for _, a in blocks]

    def error(_this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> np.ndarray:
        if jac is not None:
            for i, a in enumerate(mats):
                jac[i] = a
        return sum((a @ values.atVector(k) for k, a in blocks), -b)

    return gtsam.CustomFactor(unit, keys, error)


def clock_transition_factor(
    key_from: int,
    key_to: int,
    dt_s: float,
    offset_density_m_per_sqrt_s: float,
    drift_density_m_per_s_per_sqrt_s: float,
) -> gtsam.LinearContainerFactor:
    """The clock's exact random-walk motion from one keyframe state to the next.

    Args:
        key_from: Key of the earlier state ``x_k`` (Vector2, [m, m/s]).
        key_to: Key of the later state ``x_{k+1}``.
        dt_s: ``t_{k+1} − t_k`` > 0, seconds.
        offset_density_m_per_sqrt_s: ``c ×`` the Clock's ``offset_density``.
        drift_density_m_per_s_per_sqrt_s: ``c ×`` the Clock's ``drift_density``.

    Raises:
        RecordError: see :func:`transition_whitener`; or ``key_from == key_to``.
    """
    distinct_keys([key_from, key_to], "clock transition")
    w = transition_whitener(dt_s, offset_density_m_per_sqrt_s, drift_density_m_per_s_per_sqrt_s)
    blocks = [(key_from, -w @ transition_matrix(dt_s)), (key_to, w)]
    return _linear_factor(blocks, np.zeros(2))  # type: ignore[return-value]  # 2 keys: C++


def clock_wander_start_factor(
    key: int,
    dt_s: float,
    offset_density_m_per_sqrt_s: float,
    drift_density_m_per_s_per_sqrt_s: float,
) -> gtsam.LinearContainerFactor:
    """The first state of a clock's accumulated noise ``w`` in the anchored form: ``w`` is
    exactly zero at the take-off state's stamp, so ``dt_s`` later it is ``N(0, Q(dt_s))``.

    The transition from a known zero state: ``W·w = 0`` with ``W`` the whitener of ``Q``.

    Raises:
        RecordError: see :func:`transition_whitener`.
    """
    w = transition_whitener(dt_s, offset_density_m_per_sqrt_s, drift_density_m_per_s_per_sqrt_s)
    return _linear_factor([(key, w)], np.zeros(2))  # type: ignore[return-value]  # 1 key: C++


def clock_reading_prior_factor(
    reads: ClockReads, mean_m: StateLike, sigma_m: Sequence[float | None]
) -> gtsam.NonlinearFactor | None:
    """A prior on a clock at a stamp read through ``reads``: ``c·δ(t)`` and ``c·β(t)``.

    The offset row is ``Σ (x_j[0] + x_j[1]·dt_j)``, the rate row ``Σ x_j[1]`` (a second Clock
    message of a drone, whose state at its stamp is the anchor read through the rate plus the
    accumulated noise). A ``None`` sigma drops that row; a sigma of 0 becomes
    :data:`KNOWN_SIGMA_M`.

    Args:
        reads: the clock at the prior's stamp (at least one read).
        mean_m: ``[c·offset, c·drift]``, m and m/s.
        sigma_m: their sigmas (m, m/s) or ``None``; the caller adds the random walk since the
            reads' stamps to them.

    Returns:
        The factor (linear, exact), or None when both sigmas are None.

    Raises:
        RecordError: no read, a repeated key, a negative or non-finite number.
    """
    where = "clock reading prior"
    if not reads:
        raise RecordError(f"{where}: no clock state to put the prior on")
    distinct_keys([k for k, _ in reads], where)
    mean = [finite(f"mean_m[{i}]", m, where) for i, m in enumerate(mean_m)]
    rows: list[tuple[int, float, float]] = []  # (component, mean, sigma)
    for i, s in enumerate(sigma_m):
        if s is None:
            continue
        v = finite(f"sigma_m[{i}]", s, where)
        if v < 0.0:
            raise RecordError(f"{where}: sigma_m[{i}] must not be negative, got {v:g}")
        rows.append((i, mean[i], max(v, KNOWN_SIGMA_M)))
    if not rows:
        return None
    blocks = []
    for key, dt in reads:
        dt = finite("dt_s", dt, where)
        a = np.array([[1.0, dt] if i == 0 else [0.0, 1.0] for i, _, _ in rows])
        blocks.append((int(key), a / np.array([[sig] for _, _, sig in rows])))
    b = np.array([m / sig for _, m, sig in rows])
    return _linear_factor(blocks, b)


def clock_mean_factor(
    keys: Sequence[int],
    mean_m: StateLike,
    pinned: Sequence[bool],
    sigma_m: float = MEAN_HOLD_SIGMA_M,
) -> gtsam.NonlinearFactor:
    """The gauge of clocks whose common mode nothing measures: their mean offset and/or rate
    held at ``mean_m`` (m, m/s) with ``sigma_m`` (m, m/s; as tight as the data hold their
    differences, see :data:`MEAN_HOLD_SIGMA_M`).

    For clocks with identical priors the mean and the differences are independent a priori,
    so holding the mean leaves the differences (all that TDOA and peer syncs see) exactly as
    they were, and keeps the elimination determinate: with the mean free, its information
    (from priors alone) was 1e8 times below the differences' and GTSAM's Cholesky took the
    system for indeterminate.

    Args:
        keys: the take-off states of the clocks (at least one).
        mean_m: ``[c·offset, c·drift]`` the mean is held at.
        pinned: which of the two components is held (at least one).
        sigma_m: the hold's sigma, > 0.

    Raises:
        RecordError: no key or nothing pinned, a repeated key, a non-finite mean.
    """
    where = "clock mean"
    if not keys or not any(pinned):
        raise RecordError(f"{where}: needs at least one clock and one component")
    distinct_keys(list(keys), where)
    rows = [i for i in (0, 1) if pinned[i]]
    hold = finite("sigma_m", sigma_m, where)
    if hold <= 0.0:
        raise RecordError(f"{where}: sigma_m must be positive, got {hold:g}")
    mean = [finite(f"mean_m[{i}]", mean_m[i], where) for i in rows]
    n = len(keys)
    blocks = [
        (
            int(k),
            np.array([[1.0, 0.0] if i == 0 else [0.0, 1.0] for i in rows]) / (n * hold),
        )
        for k in keys
    ]
    return _linear_factor(blocks, np.array(mean) / hold)


def clock_prior_factor(
    key: int, mean_m: StateLike, sigma_m: Sequence[float | None]
) -> gtsam.PriorFactorVector | None:
    """GTSAM's prior on a clock state; a ``None`` sigma leaves that component free.

    An infinite sigma whitens its row by exactly zero (no information, no error), so a prior
    on the offset alone is exact, as in :mod:`rfgraph.factors.altitude`. A sigma of 0 (known
    exactly) becomes :data:`KNOWN_SIGMA_M`.

    Args:
        key: Key of the state (Vector2).
        mean_m: ``[c·offset, c·drift]``, m and m/s (:func:`clock_state_prior_m`).
        sigma_m: their sigmas (m, m/s) or ``None``.

    Returns:
        The factor, or None when both sigmas are None (the prior says nothing).

    Raises:
        RecordError: a negative or non-finite sigma or mean.
    """
    where = "clock prior"
    mean = np.array([finite(f"mean_m[{i}]", m, where) for i, m in enumerate(mean_m)])
    if mean.shape != (2,) or len(sigma_m) != 2:
        raise RecordError(f"{where}: a clock state has 2 components, got {mean_m!r}")
    if all(s is None for s in sigma_m):
        return None
    sig = []
    for i, s in enumerate(sigma_m):
        if s is None:
            sig.append(math.inf)
            continue
        v = finite(f"sigma_m[{i}]", s, where)
        if v < 0.0:
            raise RecordError(f"{where}: sigma_m[{i}] must not be negative, got {v:g}")
        sig.append(max(v, KNOWN_SIGMA_M))
    sigmas = np.array(sig) / STATE_UNIT_M
    return gtsam.PriorFactorVector(
        key, mean / STATE_UNIT_M, gtsam.noiseModel.Diagonal.Sigmas(sigmas)
    )


def _read_blocks(reads: ClockReads, sign: float, where: str) -> list[tuple[int, np.ndarray]]:
    out = []
    for key, dt in reads:
        out.append((int(key), sign * np.array([[1.0, finite("dt_s", dt, where)]])))
    return out


def clock_offset_factor(
    reads_drone: ClockReads,
    reads_peer: ClockReads,
    offset_m: float,
    sigma_m: float,
) -> gtsam.NonlinearFactor:
    """A measured offset (ClockOffset): ``c·δ_drone(t) − c·δ_peer(t) − c·offset``.

    Args:
        reads_drone: the drone's clock at the measurement's stamp.
        reads_peer: the peer's; empty for a sync against the base clock (or a peer on it).
        offset_m: ``c ×`` the measured offset, metres.
        sigma_m: ``c ×`` its sigma, metres, > 0.

    Raises:
        RecordError: no clock state on either side (it would measure nothing), a repeated
            key, or a bad number.
    """
    where = "clock offset factor"
    m = finite("offset_m", offset_m, where)
    sigma = finite("sigma_m", sigma_m, where)
    if sigma <= 0.0:
        raise RecordError(f"{where}: sigma_m must be positive, got {sigma:g}")
    blocks = _read_blocks(reads_drone, 1.0, where) + _read_blocks(reads_peer, -1.0, where)
    if not blocks:
        raise RecordError(f"{where}: neither receiver has a clock state: nothing is measured")
    distinct_keys([k for k, _ in blocks], where)
    return _linear_factor([(k, a / sigma) for k, a in blocks], np.array([m / sigma]))


# --------------------------------------------------------------------- TDOA with clocks


def tdoa_clock_residual_and_jacobians(
    base_T_a: Matrix4,
    base_T_b: Matrix4,
    base_p_emitter: Vec3,
    tdoa_m: float,
    clock_a: Sequence[tuple[Sequence[float], float]] = (),
    clock_b: Sequence[tuple[Sequence[float], float]] = (),
    body_t_antenna: object = None,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, list[np.ndarray], list[np.ndarray]]:
    """Residual of one TDOA pair between receivers on their own clocks, and its Jacobians.

    ``r = |e − p_a| − |e − p_b| + c·δ_a(t) − c·δ_b(t) − tdoa_m``.

    Args:
        base_T_a, base_T_b: 4x4 poses of receivers a and b.
        base_p_emitter: (3,) emitter position, metres, base frame.
        tdoa_m: ``c · tdoa_s``, metres.
        clock_a, clock_b: each receiver's reads as ``(state value, dt_s)`` pairs (the
            state in :data:`STATE_UNIT_M`); empty for a receiver on the base clock.
        body_t_antenna: ``None``, (3,) for both, or (2, 3) for (a, b); metres, body frame.

    Returns:
        ``(r, dr_dpose_a (6,), dr_dpose_b (6,), dr_demitter (3,), dr_dclock_a, dr_dclock_b)``;
        the clock Jacobians are one (2,) row per read: ``±U·[1, dt_s]``.
    """
    where = "tdoa clock"
    la, lb = lever_arms(body_t_antenna, 2, where)
    e = as_point(base_p_emitter, where)
    ra, ja, ua = range_terms(as_rows(base_T_a, where), e, la)
    rb, jb, ub = range_terms(as_rows(base_T_b, where), e, lb)
    bias = sum(clock_offset_m(x, dt) for x, dt in clock_a)
    bias -= sum(clock_offset_m(x, dt) for x, dt in clock_b)
    r = ra - rb + bias - float(tdoa_m)
    j_e = np.array([ua[0] - ub[0], ua[1] - ub[1], ua[2] - ub[2]])
    j_ca = [STATE_UNIT_M * np.array([1.0, float(dt)]) for _, dt in clock_a]
    j_cb = [-STATE_UNIT_M * np.array([1.0, float(dt)]) for _, dt in clock_b]
    return r, np.array(ja), -np.array(jb), j_e, j_ca, j_cb


def tdoa_clock_factor(
    key_a: int,
    key_b: int,
    key_emitter: int,
    tdoa_m: float,
    sigma_m: float,
    *,
    clock_a: ClockReads = (),
    clock_b: ClockReads = (),
    robust: RobustKernel | None = None,
    robust_k: float | None = None,
    body_t_antenna: object = None,
) -> gtsam.CustomFactor:
    """A factor on (pose a, pose b, emitter, a's clock states, b's clock states) for one TDOA.

    With both reads empty it is :func:`rfgraph.factors.tdoa_factor`'s model; the estimators
    keep using the C++ form there (``tdoa_pseudorange_factors``).

    Args:
        key_a, key_b: Keys of the receivers' ``gtsam.Pose3``.
        key_emitter: Key of the emitter's ``gtsam.Point3``.
        tdoa_m: ``c * tdoa_s`` (arrival at a minus arrival at b, on each receiver's clock).
        sigma_m: Residual standard deviation, metres (``c * sigma_s``).
        clock_a, clock_b: each receiver's :data:`ClockReads` at the measurement's stamp.
        robust, robust_k: Optional kernel and threshold, see :func:`noise_model`.
        body_t_antenna: ``None``, (3,) shared lever arm, or (2, 3) for (a, b); metres, body.

    Raises:
        RecordError: Non-finite measurement or dt, bad sigma, or a repeated key.
        ConfigError: Bad kernel or lever arm.
    """
    where = "tdoa clock factor"
    reads = [(int(k), finite("dt_s", dt, where), 1.0) for k, dt in clock_a]
    reads += [(int(k), finite("dt_s", dt, where), -1.0) for k, dt in clock_b]
    keys = [key_a, key_b, key_emitter, *(k for k, _, _ in reads)]
    distinct_keys(keys, where)
    m = finite("tdoa_m", tdoa_m, where)
    la, lb = lever_arms(body_t_antenna, 2, where)
    clock_rows = [STATE_UNIT_M * np.array([[sign, sign * dt]]) for _, dt, sign in reads]

    def error(_this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> np.ndarray:
        e = values.atPoint3(key_emitter).tolist()
        ra, ja, ua = range_terms(values.atPose3(key_a).matrix().tolist(), e, la)
        rb, jb, ub = range_terms(values.atPose3(key_b).matrix().tolist(), e, lb)
        bias = 0.0
        for k, dt, sign in reads:
            x = values.atVector(k)
            bias += sign * STATE_UNIT_M * (x[0] + x[1] * dt)
        if jac is not None:
            jac[0] = np.array([ja])
            jac[1] = -np.array([jb])
            jac[2] = np.array([[ua[0] - ub[0], ua[1] - ub[1], ua[2] - ub[2]]])
            for i, row in enumerate(clock_rows):
                jac[3 + i] = row
        return np.array([ra - rb + bias - m])

    return gtsam.CustomFactor(
        noise_model(finite("sigma_m", sigma_m, where), robust, robust_k), keys, error
    )
