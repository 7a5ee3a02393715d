"""A small TDOA problem (one snapshot window) and the scipy baseline that solves it.

The problem (:func:`window_problem`): a few seconds of a simulated flight of the ``default``
preset (3-4 drones on loops, 4 ground emitters, 1 Hz emissions) taken ``start_s`` into the
flight. Unknowns: every drone pose of the window (one per Odometry message, Pose3) and every
emitter position (Point3). Factors:

- odometry: the SE(3) increment between consecutive poses, residual
  ``Log(Z^-1 T_i^-1 T_j) / sigma`` (GTSAM's ``BetweenFactorPose3``);
- a prior on each drone's first pose of the window (what the previous window left), at its
  dead-reckoned pose, residual ``Log(P^-1 T) / sigma`` (GTSAM's ``PriorFactorPose3``);
- TDOA: ``(|e - p_a| - |e - p_b| - c * tdoa) / sigma``, each attached to the nearest pose of
  each receiver (within 50 ms; both solvers see the same attachment).

No robust kernel. Starting point, the same for every solver: poses dead-reckoned from the
PosePrior at t = 0 through the odometry; emitters at the truth plus a seeded N(0, 30 m) offset
per axis (a benchmark start, not an estimator output).

The scipy baseline (:func:`solve_scipy`): ``scipy.optimize.least_squares`` (trust-region
reflective, LSMR, finite differences grouped by ``jac_sparsity``, ``x_scale="jac"``; with the
default unit scaling it had not converged after 2000 evaluations, ~50 s, here) on a local
parametrisation of each pose ``R = R0 Exp(d_rot)``, ``t = t0 + d_t``. Its ``cost`` is
``0.5 * sum(r^2)``, the same number as GTSAM's ``graph.error``; ``ftol`` is the relative cost
decrease at which to stop, the same criterion as ``SolverParams.relative_tolerance``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse
from scipy.optimize import least_squares
from scipy.spatial.transform import Rotation

from rfgraph.datasets import preset, simulate
from rfgraph.model import Odometry, PosePrior, Tdoa

ATTACH_S = 0.05
"""A TDOA is attached to the nearest pose of its receiver within this (s)."""


@dataclass(frozen=True)
class TdoaWindow:
    """A TDOA window as plain arrays (P poses, B odometry increments, Q priors, T TDOAs)."""

    drones: tuple[str, ...]
    emitters: tuple[str, ...]
    pose_drone: np.ndarray
    """(P,) drone index of each pose."""
    pose_stamp: np.ndarray
    """(P,) stamp of each pose, s."""
    R0: np.ndarray
    """(P, 3, 3) initial rotations base_R_body."""
    t0: np.ndarray
    """(P, 3) initial positions, m."""
    between: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    """(i (B,), j (B,), Z_R (B, 3, 3), Z_t (B, 3) m, sigma (B, 6) [rad x3, m x3])."""
    prior: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    """(pose index (Q,), P_R (Q, 3, 3), P_t (Q, 3) m, sigma (Q, 6))."""
    tdoa: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]
    """(pose a (T,), pose b (T,), emitter (T,), range difference (T,) m, sigma (T,) m)."""
    e0: np.ndarray
    """(M, 3) initial emitter positions, m."""
    emitter_truth: np.ndarray
    """(M, 3) true emitter positions, m (for reporting only)."""

    @property
    def sizes(self) -> dict[str, int]:
        return {
            "drones": len(self.drones),
            "poses": int(self.t0.shape[0]),
            "emitters": len(self.emitters),
            "odometry": int(self.between[0].size),
            "tdoa": int(self.tdoa[0].size),
            "unknowns": int(6 * self.t0.shape[0] + 3 * self.e0.shape[0]),
        }


def _matrix(q_xyzw) -> np.ndarray:
    return Rotation.from_quat(np.asarray(q_xyzw)).as_matrix()


def window_problem(
    drones: int = 4,
    window_s: float = 5.0,
    start_s: float = 60.0,
    seed: int = 1,
    prior_sigma_m: float = 0.3,
    prior_sigma_rad: float = 0.01,
    emitter_offset_m: float = 30.0,
) -> TdoaWindow:
    """Build the TDOA window from a simulated ``default`` flight (see the module docstring).

    Args:
        drones: number of drones.
        window_s: length of the window, s.
        start_s: stamp at which the window starts, s.
        seed: simulation seed (also seeds the emitter start offsets).
        prior_sigma_m: position sigma of each drone's first-pose prior, m.
        prior_sigma_rad: rotation sigma of that prior, rad.
        emitter_offset_m: sigma of the emitter start offset from the truth, m.
    """
    flight = simulate(preset("default", drones=drones, duration=start_s + window_s, seed=seed))
    ids = flight.drone_ids
    end_s = start_s + window_s
    priors = {r.drone: r for r in flight.records if isinstance(r, PosePrior)}
    R_list, t_list, drone_of, stamp_of, bi, bj, zr, zt, bs, qi = ([] for _ in range(10))
    first_index: dict[str, int] = {}
    for d_index, drone in enumerate(ids):
        odo = [r for r in flight.records if isinstance(r, Odometry) and r.drone == drone]
        pr = priors[drone]
        base_R_odom = _matrix(pr.base_q_body_xyzw) @ _matrix(odo[0].odom_q_body_xyzw).T
        base_t_odom = np.asarray(pr.base_p_body_m) - base_R_odom @ np.asarray(odo[0].odom_p_body_m)
        prev = None
        for r in odo:
            if not start_s <= r.stamp <= end_s:
                continue
            R = base_R_odom @ _matrix(r.odom_q_body_xyzw)
            t = base_R_odom @ np.asarray(r.odom_p_body_m) + base_t_odom
            k = len(t_list)
            if prev is None:
                first_index[drone] = k
            else:
                bi.append(prev[0])
                bj.append(k)
                zr.append(prev[1].T @ R)
                zt.append(prev[1].T @ (t - prev[2]))
                bs.append(np.concatenate([r.sigma_rotation_rad, r.sigma_position_m]))
            R_list.append(R)
            t_list.append(t)
            drone_of.append(d_index)
            stamp_of.append(r.stamp)
            prev = (k, R, t)
        qi.append(first_index[drone])
    pose_drone, pose_stamp = np.asarray(drone_of), np.asarray(stamp_of)
    R0, t0 = np.asarray(R_list), np.asarray(t_list)
    emitters = flight.emitter_ids
    ta, tb, te, tv, ts = [], [], [], [], []
    for r in flight.records:
        if not (isinstance(r, Tdoa) and start_s <= r.stamp <= end_s):
            continue
        a = _nearest(pose_drone, pose_stamp, ids.index(r.receiver_a), r.stamp)
        b = _nearest(pose_drone, pose_stamp, ids.index(r.receiver_b), r.stamp)
        if a is None or b is None:
            continue
        ta.append(a)
        tb.append(b)
        te.append(emitters.index(r.emitter))
        tv.append(r.range_difference_m)
        ts.append(r.sigma_m)
    truth = flight.emitter_positions()
    rng = np.random.default_rng(seed)
    qsig = np.array([prior_sigma_rad] * 3 + [prior_sigma_m] * 3)
    qi_arr = np.asarray(qi)
    return TdoaWindow(
        drones=ids,
        emitters=emitters,
        pose_drone=pose_drone,
        pose_stamp=pose_stamp,
        R0=R0,
        t0=t0,
        between=(np.asarray(bi), np.asarray(bj), np.asarray(zr), np.asarray(zt), np.asarray(bs)),
        prior=(qi_arr, R0[qi_arr].copy(), t0[qi_arr].copy(), np.tile(qsig, (len(qi), 1))),
        tdoa=(np.asarray(ta), np.asarray(tb), np.asarray(te), np.asarray(tv), np.asarray(ts)),
        e0=truth + rng.normal(0.0, emitter_offset_m, truth.shape),
        emitter_truth=truth,
    )


def _nearest(pose_drone: np.ndarray, pose_stamp: np.ndarray, drone: int, stamp: float):
    idx = np.nonzero(pose_drone == drone)[0]
    if idx.size == 0:
        return None
    k = idx[np.argmin(np.abs(pose_stamp[idx] - stamp))]
    return int(k) if abs(pose_stamp[k] - stamp) <= ATTACH_S else None


# --- the cost, in NumPy ----------------------------------------------------------------------


def _vee(A: np.ndarray) -> np.ndarray:
    return np.stack([A[:, 2, 1], A[:, 0, 2], A[:, 1, 0]], axis=1)


def _skew(w: np.ndarray) -> np.ndarray:
    z = np.zeros(len(w))
    return np.stack(
        [
            np.stack([z, -w[:, 2], w[:, 1]], 1),
            np.stack([w[:, 2], z, -w[:, 0]], 1),
            np.stack([-w[:, 1], w[:, 0], z], 1),
        ],
        1,
    )


def log_se3(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """GTSAM's ``Pose3.Logmap`` ([rotation, translation]) of n poses, away from angle pi.

    Args:
        R: (n, 3, 3) rotations.
        t: (n, 3) translations, m.

    Returns:
        (n, 6) tangent vectors.
    """
    cos = np.clip((np.einsum("nii->n", R) - 1.0) / 2.0, -1.0, 1.0)
    theta = np.arccos(cos)
    small = theta < 1e-4
    safe = np.where(small, 1.0, theta)
    f = np.where(small, 0.5 + theta**2 / 12.0, safe / (2.0 * np.sin(safe)))
    w = f[:, None] * _vee(R - np.transpose(R, (0, 2, 1)))
    c = np.where(small, 1.0 / 12.0, (1.0 - safe / (2.0 * np.tan(safe / 2.0))) / safe**2)
    W = _skew(w)
    Wt = np.einsum("nij,nj->ni", W, t)
    u = t - 0.5 * Wt + c[:, None] * np.einsum("nij,nj->ni", W, Wt)
    return np.concatenate([w, u], axis=1)


def _poses(pb: TdoaWindow, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = pb.t0.shape[0]
    d = x[: 6 * n].reshape(n, 6)
    R = pb.R0 @ Rotation.from_rotvec(d[:, :3]).as_matrix()
    t = pb.t0 + d[:, 3:]
    return R, t, x[6 * n :].reshape(-1, 3)


def residuals(pb: TdoaWindow, x: np.ndarray) -> np.ndarray:
    """Whitened residuals at ``x`` = [d_rot, d_t per pose (6P), emitters (3M)]."""
    R, t, e = _poses(pb, x)
    i, j, zr, zt, bs = pb.between
    Rt_i = np.transpose(R[i], (0, 2, 1))
    Rij = Rt_i @ R[j]
    tij = np.einsum("nij,nj->ni", Rt_i, t[j] - t[i])
    ZrT = np.transpose(zr, (0, 2, 1))
    r_odo = log_se3(ZrT @ Rij, np.einsum("nij,nj->ni", ZrT, tij - zt)) / bs
    q, pr, pt, qs = pb.prior
    PrT = np.transpose(pr, (0, 2, 1))
    r_pri = log_se3(PrT @ R[q], np.einsum("nij,nj->ni", PrT, t[q] - pt)) / qs
    a, b, k, v, s = pb.tdoa
    pred = np.linalg.norm(e[k] - t[a], axis=1) - np.linalg.norm(e[k] - t[b], axis=1)
    return np.concatenate([r_odo.ravel(), r_pri.ravel(), (pred - v) / s])


def sparsity(pb: TdoaWindow) -> scipy.sparse.csr_matrix:
    """Which residual depends on which unknown (rows as in :func:`residuals`)."""
    n = pb.t0.shape[0]
    rows, cols = [], []
    row = 0
    for i, j in zip(*pb.between[:2], strict=True):
        for r in range(6):
            for p in (i, j):
                rows += [row + r] * 6
                cols += list(range(6 * p, 6 * p + 6))
        row += 6
    for q in pb.prior[0]:
        for r in range(6):
            rows += [row + r] * 6
            cols += list(range(6 * q, 6 * q + 6))
        row += 6
    for a, b, k in zip(*pb.tdoa[:3], strict=True):
        for c in (6 * a + 3, 6 * b + 3, 6 * n + 3 * k):
            rows += [row] * 3
            cols += [c, c + 1, c + 2]
        row += 1
    shape = (row, 6 * n + 3 * pb.e0.shape[0])
    return scipy.sparse.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=shape)


@dataclass(frozen=True)
class ScipyOutcome:
    emitters_m: np.ndarray
    initial_cost: float
    final_cost: float
    nfev: int
    njev: int
    status: int
    seconds: float


def solve_scipy(pb: TdoaWindow, ftol: float = 1e-7, max_nfev: int = 1000) -> ScipyOutcome:
    """Solve the window with ``least_squares`` (sparse finite-difference Jacobian).

    Args:
        pb: the problem.
        ftol: stop when the relative decrease of the cost falls below this.
        max_nfev: cap on function evaluations.

    Returns:
        Emitters, costs (0.5 * sum r^2), evaluation counts and the solve time (s); the time
        excludes building the sparsity pattern (done once per problem, like graph building).
    """
    pattern = sparsity(pb)
    x0 = np.concatenate([np.zeros(6 * pb.t0.shape[0]), pb.e0.ravel()])
    t0 = time.perf_counter()
    res = least_squares(
        lambda x: residuals(pb, x),
        x0,
        jac_sparsity=pattern,
        method="trf",
        tr_solver="lsmr",
        x_scale="jac",
        ftol=ftol,
        xtol=None,
        gtol=None,
        max_nfev=max_nfev,
    )
    seconds = time.perf_counter() - t0
    r0 = residuals(pb, x0)
    _, _, e = _poses(pb, res.x)
    return ScipyOutcome(
        e.copy(),
        float(0.5 * r0 @ r0),
        float(res.cost),
        int(res.nfev),
        int(res.njev or 0),
        int(res.status),
        seconds,
    )
