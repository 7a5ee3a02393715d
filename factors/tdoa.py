"""TDOA between two receivers on a shared clock: the range difference to one emitter.

Model (metres): ``r = (|e - p_a| - |e - p_b|) - tdoa_m`` with ``p_a``, ``p_b`` the antennas of
receivers a and b (see :mod:`rfgraph.factors.antenna`) and ``tdoa_m = c * tdoa_s``. An emitter
closer to a than to b makes ``|e - p_a| - |e - p_b|`` negative, as a negative ``tdoa_s`` does
(arrival at a minus arrival at b).

Three GTSAM forms of the model:

- :func:`tdoa_pseudorange_factors`: one pair as two GTSAM C++ range-plus-offset factors and a
  scalar offset variable; exactly the same cost once the offset is minimised out. The batch
  smoother uses it: C++ linearisation, no Python callback.
- :func:`tdoa_factor`: one pair, one residual (Python ``CustomFactor``).
- :func:`tdoa_pairs_factor`: any pairs on one emitter (the pairs of one emission), ``n``
  residuals in one Python callback, each pose read once. Fewer callbacks is what makes TDOA
  cheap from Python (see ``benchmarks/factors.py``); the online estimator uses it (see
  ``rfgraph.estimation.online`` for why not the pseudo-range form). With a robust kernel each
  of its residuals is down-weighted on its own.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import gtsam
import numpy as np

from rfgraph.errors import ConfigError, RecordError
from rfgraph.factors._checks import distinct_keys, finite
from rfgraph.factors.antenna import Matrix4, Vec3, as_point, as_rows, lever_arms, range_terms
from rfgraph.factors.noise import DEFAULT_ROBUST_K, RobustKernel, noise_model

LeverArms = np.ndarray | Sequence[float] | Sequence[Sequence[float] | None] | None
"""``None``, one (3,) lever arm shared by every receiver, or one row (or ``None``) each."""


def tdoa_residual_and_jacobians(
    base_T_a: Matrix4,
    base_T_b: Matrix4,
    base_p_emitter: Vec3,
    tdoa_m: float,
    body_t_antenna: LeverArms = None,
) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
    """Residual of one TDOA pair and its Jacobians.

    Args:
        base_T_a: 4x4 pose of receiver a (body in base frame).
        base_T_b: 4x4 pose of receiver b.
        base_p_emitter: (3,) emitter position, metres, base frame.
        tdoa_m: Measured range difference ``c * (t_arrival_a - t_arrival_b)``, metres.
        body_t_antenna: ``None``, one (3,) lever arm for both receivers, or (2, 3) (a, b);
            metres, body frame.

    Returns:
        ``(r, dr_dpose_a (6,), dr_dpose_b (6,), dr_demitter (3,))``, ``r`` in metres.
    """
    r, j_ref, j_other, j_e = tdoa_emission_residuals_and_jacobians(
        base_T_a, [base_T_b], base_p_emitter, [tdoa_m], body_t_antenna
    )
    return float(r[0]), j_ref[0], j_other[0], j_e[0]


def tdoa_emission_residuals_and_jacobians(
    base_T_ref: Matrix4,
    base_T_others: Sequence[Matrix4],
    base_p_emitter: Vec3,
    tdoa_m: Sequence[float] | np.ndarray,
    body_t_antenna: LeverArms = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Residuals of the pairs (ref, other_i) of one emission and their Jacobians.

    Args:
        base_T_ref: 4x4 pose of the reference receiver.
        base_T_others: n 4x4 poses of the other receivers.
        base_p_emitter: (3,) emitter position, metres, base frame.
        tdoa_m: (n,) range differences ``c * (t_ref - t_other_i)``, metres.
        body_t_antenna: ``None``, one (3,) lever arm for all, or (n + 1, 3) (ref first).

    Returns:
        ``(r (n,), dr_dref (n, 6), dr_dother (n, 6), dr_demitter (n, 3))`` where row i of
        ``dr_dother`` is the derivative of ``r[i]`` w.r.t. other_i (it does not depend on the
        other receivers).
    """
    where = "tdoa"
    others = [as_rows(t, where) for t in base_T_others]
    tdoa = [float(x) for x in np.atleast_1d(np.asarray(tdoa_m, dtype=float))]
    if len(tdoa) != len(others):
        raise ConfigError(f"{where}: {len(others)} other receivers but {len(tdoa)} tdoa_m values")
    arms = lever_arms(body_t_antenna, len(others) + 1, where)
    r, j_ref, j_other, j_e = _emission(
        as_rows(base_T_ref, where), others, as_point(base_p_emitter, where), tdoa, arms
    )
    return np.array(r), np.array(j_ref), np.array(j_other), np.array(j_e)


def _emission(
    base_T_ref: Matrix4,
    base_T_others: Sequence[Matrix4],
    e: Vec3,
    tdoa_m: Sequence[float],
    arms: Sequence[Vec3 | None],
) -> tuple[list[float], list[list[float]], list[list[float]], list[list[float]]]:
    """The model on plain floats (the hot path of :func:`tdoa_factor`); rows as described
    above."""
    r0, j0, (u0x, u0y, u0z) = range_terms(base_T_ref, e, arms[0])
    res, j_ref, j_other, j_e = [], [], [], []
    for i, pose in enumerate(base_T_others):
        ri, ji, (uix, uiy, uiz) = range_terms(pose, e, arms[i + 1])
        res.append(r0 - ri - tdoa_m[i])
        j_ref.append(j0)
        j_other.append([-x for x in ji])
        j_e.append([u0x - uix, u0y - uiy, u0z - uiz])
    return res, j_ref, j_other, j_e


def tdoa_factor(
    key_a: int,
    key_b: int,
    key_emitter: int,
    tdoa_m: float,
    sigma_m: float,
    *,
    robust: RobustKernel | None = None,
    robust_k: float | None = None,
    body_t_antenna: LeverArms = None,
) -> gtsam.CustomFactor:
    """A factor on (pose a, pose b, emitter) for one TDOA pair.

    Args:
        key_a: Key of receiver a's ``gtsam.Pose3``.
        key_b: Key of receiver b's ``gtsam.Pose3``.
        key_emitter: Key of the emitter's ``gtsam.Point3``.
        tdoa_m: ``c * tdoa_s`` (arrival at a minus arrival at b), metres.
        sigma_m: Residual standard deviation, metres (``c * sigma_s``).
        robust: Optional kernel, see :func:`rfgraph.factors.noise.noise_model`.
        robust_k: Kernel threshold in sigmas (default per kernel).
        body_t_antenna: ``None``, (3,) shared lever arm, or (2, 3) for (a, b); metres, body.

    Raises:
        RecordError: Non-finite measurement, bad sigma, or ``key_a == key_b``.
        ConfigError: Bad kernel or lever arm.
    """
    where = "tdoa factor"
    distinct_keys([key_a, key_b, key_emitter], where)
    m = finite("tdoa_m", tdoa_m, where)
    la, lb = lever_arms(body_t_antenna, 2, where)

    def error(_this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> np.ndarray:
        e = values.atPoint3(key_emitter).tolist()
        ra, ja, ua = range_terms(values.atPose3(key_a).matrix().tolist(), e, la)
        rb, jb, ub = range_terms(values.atPose3(key_b).matrix().tolist(), e, lb)
        if jac is not None:
            jac[0] = np.array([ja])
            jac[1] = -np.array([jb])
            jac[2] = np.array([[ua[0] - ub[0], ua[1] - ub[1], ua[2] - ub[2]]])
        return np.array([ra - rb - m])

    return gtsam.CustomFactor(
        noise_model(finite("sigma_m", sigma_m, where), robust, robust_k),
        [key_a, key_b, key_emitter],
        error,
    )


def tdoa_pairs_factor(
    pair_keys: Sequence[tuple[int, int]],
    key_emitter: int,
    tdoa_m: Sequence[float] | np.ndarray,
    sigma_m: float | Sequence[float] | np.ndarray,
    *,
    robust: RobustKernel | None = None,
    robust_k: float | None = None,
    body_t_antenna: Sequence[LeverArms] | None = None,
) -> gtsam.CustomFactor:
    """One factor for any n pairs (a_i, b_i) on one emitter: n residuals, one callback.

    Residual i is that of :func:`tdoa_factor` on ``pair_keys[i]``. A pose shared by several
    pairs (the pairs of one emission: (a, b), (a, c), (b, c)) is read once per callback, and
    each (pose, lever arm) distance is computed once. The pairs are treated as independent
    (diagonal noise, one kernel per residual): the
    linearisation is exactly that of the n pair factors stacked. Only the factor's scalar
    ``error()`` differs under a kernel (GTSAM applies it to the whitened norm), which iSAM2
    does not use.

    Args:
        pair_keys: n pairs ``(key_a, key_b)`` of ``gtsam.Pose3`` keys, a != b in each.
        key_emitter: Key of the emitter's ``gtsam.Point3``.
        tdoa_m: (n,) ``c * tdoa_s`` of each pair (arrival at a minus arrival at b), metres.
        sigma_m: Residual standard deviation(s), metres: one number or (n,).
        robust: Optional kernel, applied to each residual separately.
        robust_k: Kernel threshold in sigmas (default per kernel).
        body_t_antenna: ``None``, or one entry per pair as in :func:`tdoa_factor` (``None``,
            (3,) for both, or (2, 3) for (a, b)); metres, body frame.

    Raises:
        RecordError: No pair, mismatched lengths, non-finite measurement, bad sigma, or a pair
            whose keys repeat.
        ConfigError: Bad kernel or lever arm.
    """
    where = "tdoa pairs factor"
    pairs = [(int(a), int(b)) for a, b in pair_keys]
    n = len(pairs)
    if n == 0:
        raise RecordError(f"{where}: needs at least one pair")
    for a, b in pairs:
        distinct_keys([a, b, key_emitter], where)
    if isinstance(tdoa_m, np.ndarray):
        tdoa_m = tdoa_m.tolist()
    tdoa = [finite("tdoa_m", x, where) for x in tdoa_m]
    if len(tdoa) != n:
        raise RecordError(f"{where}: {n} pairs but {len(tdoa)} tdoa_m values")
    sigmas = [sigma_m] if isinstance(sigma_m, int | float | np.number) else list(sigma_m)
    sigmas = [finite("sigma_m", x, where) for x in sigmas]
    if len(sigmas) not in (1, n):
        raise RecordError(f"{where}: sigma_m must be one number or {n}, got {sigma_m!r}")
    arms = [None] * n if body_t_antenna is None else list(body_t_antenna)
    if len(arms) != n:
        raise ConfigError(f"{where}: body_t_antenna must have one entry per pair ({n})")
    pose_keys = list(dict.fromkeys(k for pair in pairs for k in pair))
    column = {k: i for i, k in enumerate(pose_keys)}
    # the distinct receivers (pose, lever arm) and, per pair, the indices of its two
    receivers: list[tuple[int, tuple[float, float, float] | None]] = []
    sides: list[tuple[int, int]] = []
    for (a, b), arm in zip(pairs, arms, strict=True):
        ends = []
        for key, lever in zip((a, b), lever_arms(arm, 2, where), strict=True):
            receiver = (column[key], lever)
            if receiver not in receivers:
                receivers.append(receiver)
            ends.append(receivers.index(receiver))
        sides.append((ends[0], ends[1]))
    # per pair, where its two Jacobian blocks start in a row over all keys
    starts = [(6 * receivers[i][0], 6 * receivers[j][0]) for i, j in sides]
    n_poses = len(pose_keys)
    width = 6 * n_poses + 3

    memo: list = [None, None, None]  # the last linearisation: inputs, residuals, blocks

    def error(_this: gtsam.CustomFactor, values: gtsam.Values, jac: list | None) -> np.ndarray:
        e_arr = values.atPoint3(key_emitter)
        arrays = [values.atPose3(k).matrix() for k in pose_keys]
        point = e_arr.tobytes() + b"".join(a.tobytes() for a in arrays)
        if jac is not None and memo[0] == point:  # see factors.LINEARISATION_MEMO
            for c, block in enumerate(memo[2]):
                jac[c] = block
            return memo[1]
        e = e_arr.tolist()
        mats = [a.tolist() for a in arrays]
        terms = [range_terms(mats[p], e, lever) for p, lever in receivers]
        res = np.array(
            [terms[i][0] - terms[j][0] - m for (i, j), m in zip(sides, tdoa, strict=True)]
        )
        if jac is not None:
            rows = []
            for (i, j), (sa, sb) in zip(sides, starts, strict=True):
                _, ja, ua = terms[i]
                _, jb, ub = terms[j]
                row = [0.0] * width
                row[sa : sa + 6] = ja
                row[sb : sb + 6] = [-x for x in jb]
                row[-3:] = [ua[0] - ub[0], ua[1] - ub[1], ua[2] - ub[2]]
                rows.append(row)
            a = np.array(rows)
            blocks = [a[:, 6 * c : 6 * c + 6] for c in range(n_poses)] + [a[:, -3:]]
            for c, block in enumerate(blocks):
                jac[c] = block
            memo[:] = [point, res, blocks]
        return res

    if len(sigmas) == 1 or all(x == sigmas[0] for x in sigmas):
        sigma: float | list[float] = [sigmas[0]] * n if n > 1 else sigmas[0]
    else:
        sigma = sigmas
    model = noise_model(sigma, robust, robust_k)
    return gtsam.CustomFactor(model, [*pose_keys, key_emitter], error)


def tdoa_pseudorange_factors(
    key_a: int,
    key_b: int,
    key_emitter: int,
    key_offset: int,
    tdoa_m: float,
    sigma_m: float,
    *,
    robust: RobustKernel | None = None,
    robust_k: float | None = None,
    body_t_antenna: LeverArms = None,
) -> gtsam.NonlinearFactorGraph:
    """One TDOA pair as two GTSAM C++ factors sharing a scalar offset variable.

    With ``b`` the offset (a ``float`` variable at ``key_offset``, metres) the two residuals
    are GTSAM's ``RangeFactorWithTransformBias3D``::

        f_a = |e - p_a| + b - tdoa_m        f_b = |e - p_b| + b

    each with sigma ``sigma_m / sqrt(2)``. ``f_a - f_b`` is the TDOA residual of
    :func:`tdoa_factor`, and minimising ``f_a^2 + f_b^2`` over ``b`` (at
    ``b = (tdoa_m - |e - p_a| - |e - p_b|) / 2``, where ``f_a = -f_b``) leaves exactly
    ``((|e - p_a| - |e - p_b|) - tdoa_m)^2 / sigma_m^2``: the same cost, the same Gauss-Newton
    step once ``b`` is eliminated, the same marginals. ``b`` is a nuisance, like an unknown
    emission time. A kernel acts on each half with its threshold divided by sqrt(2), which for
    Huber (the default) is again exactly the kernel of the pair residual; redescending kernels
    (Cauchy, Tukey) agree with it up to their threshold and weigh a gross outlier a little less.

    This costs two C++ linearisations (under 1 us each) instead of a Python callback, and lets
    a graph with TDOA run in GTSAM's C++ optimisers; the price is one extra 1-D variable per
    pair. Initialise ``b`` with :func:`tdoa_offset_initial`.

    Args:
        key_a, key_b: Keys of the receivers' ``gtsam.Pose3``.
        key_emitter: Key of the emitter's ``gtsam.Point3``.
        key_offset: Key of the pair's offset (a ``float``).
        tdoa_m: ``c * tdoa_s`` (arrival at a minus arrival at b), metres.
        sigma_m: Standard deviation of the pair residual, metres.
        robust: Optional kernel; robust_k: its threshold in sigmas of the pair residual.
        body_t_antenna: ``None``, (3,) shared lever arm, or (2, 3) for (a, b); metres, body.

    Returns:
        A ``gtsam.NonlinearFactorGraph`` of the two factors (a, then b).

    Raises:
        RecordError: Non-finite measurement, bad sigma, or a repeated key.
        ConfigError: Bad kernel or lever arm.
    """
    where = "tdoa factor"
    distinct_keys([key_a, key_b, key_emitter, key_offset], where)
    m = finite("tdoa_m", tdoa_m, where)
    sigma = finite("sigma_m", sigma_m, where)
    noise_model(sigma, robust, robust_k)  # validates the kernel and threshold as given
    half_k = None
    if robust is not None:
        half_k = (DEFAULT_ROBUST_K[robust] if robust_k is None else robust_k) / math.sqrt(2.0)
    model = noise_model(sigma / math.sqrt(2.0), robust, half_k)
    graph = gtsam.NonlinearFactorGraph()
    for key, arm, measured in zip(
        (key_a, key_b), lever_arms(body_t_antenna, 2, where), (m, 0.0), strict=True
    ):
        body_T_antenna = gtsam.Pose3(gtsam.Rot3(), np.zeros(3) if arm is None else np.array(arm))
        graph.add(
            gtsam.RangeFactorWithTransformBias3D(
                key, key_emitter, key_offset, measured, model, body_T_antenna
            )
        )
    return graph


def tdoa_offset_initial(distance_a_m: float, distance_b_m: float, tdoa_m: float) -> float:
    """The offset of :func:`tdoa_pseudorange_factors` that minimises its two residuals for
    the given antenna-emitter distances: ``(tdoa_m - d_a - d_b) / 2`` (then ``f_a = -f_b``)."""
    return 0.5 * (tdoa_m - distance_a_m - distance_b_m)
