"""An emitter's covariance where the Laplace approximation is not enough.

GTSAM's marginal covariance of an emitter is the inverse Hessian at the optimum: exact for a
Gaussian posterior. Two geometries this project flies make an emitter's posterior far from
Gaussian, and both show up as emitters tens of metres off with a covariance of a few metres
(NEES 20 to 1300 in the accuracy Monte Carlo at 30 ns):

- **Height of a far emitter.** A team flying near one altitude measures ranges that change
  with the *square* of the emitter's height offset from the team (sqrt(d^2 + dz^2)), so the
  cost is flat and quartic along the height, not quadratic: the Hessian sees a narrow valley
  where the likelihood is wide.
- **The mirror in the team's plane.** For the same reason the reflection of the emitter in the
  plane the receivers fly in fits almost as well; which side wins is decided by the little
  altitude spread the team has, and the optimiser keeps the side it was placed on.

:func:`check_emitter` looks for both around an estimate, with the trajectories held at their
estimate (the emitter's *conditional* posterior): it probes the cost out to 12 sigma along the
principal axes of the conditional Laplace covariance, the base axes and the line of sight, and
descends from the reflection of the estimate in the receivers' plane and from every probe that
rose less than a Gaussian would. If nothing is found there is nothing to add (the common case:
~80 cost evaluations, a few ms). Otherwise the conditional posterior's second moment about the
estimate is computed by importance sampling (a Student-t mixture on the estimate, the modes
found and the low probes), and its excess over the conditional Laplace covariance is what
:meth:`PosteriorCheck.covariance` adds to the joint covariance: total variance =
E[Var(e | trajectories)] + Var(E[e | trajectories]), where only the first term is taken as
non-Gaussian. A mode that fits clearly better than the estimate is reported, so that the batch
can move the emitter there and solve again.

The cost is the graph's own model: the measurements the solver kept, with their sigmas (after
sparse-keyframe growth) and its robust kernel (Huber by default; a redescending Tukey, whose
likelihood does not integrate, is taken as Gaussian), and the emitter's priors, in chi-square
units (twice the negative log-likelihood).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from rfgraph.estimation.fdoa_placement import FdoaRows, fdoa_rows
from rfgraph.estimation.fdoa_placement import whitened_residuals as fdoa_residuals
from rfgraph.estimation.fit_rows import (
    FitRows,
    PriorRows,
    antenna_rows,
    mirror,
    prior_rows,
    residuals,
    whitened,
)
from rfgraph.factors.noise import DEFAULT_ROBUST_K
from rfgraph.graph.measurement import Measurement
from rfgraph.model import EmitterPrior

PROBE_SIGMAS = (1.5, 3.0, 5.0, 8.0, 12.0)
"""Probes along each direction of :func:`_probes`, in sigmas of a Gaussian along it."""
HEAVY_FACTOR = 2.25
"""A probe at s sigmas is 'low' when its cost rises by less than s^2 / HEAVY_FACTOR: there
the likelihood is at least 1.5 times as wide as the Hessian says."""
MODE_WINDOW = 12.0
"""A distinct mode counts while its cost is within this (chi-square units) of the estimate's:
relative weight e^-6 = 0.25 %."""
MODE_SEPARATION = 3.0
"""Modes closer than this Mahalanobis distance (conditional Laplace) are the estimate's own."""
BETTER_GAIN = 2.0
"""A mode whose cost is lower by this much than the estimate's fits clearly better (a
likelihood ratio of e, as the online re-check's RECHECK_MIN_GAIN)."""
SAMPLES = 2000
"""Importance samples of the conditional posterior when it is sampled."""
T_DOF = 4.0
"""Degrees of freedom of the Student-t proposal components."""
PROPOSAL_SCALE = 1.5
"""Proposal components are 1.5 times as wide as the local Laplace covariance."""
_CHUNK = 256


@dataclass(frozen=True)
class Kernel:
    """A robust kernel on whitened residuals: "huber", "cauchy" or "none" (Gaussian), with
    its threshold in sigmas."""

    name: str = "none"
    k: float = 1.0

    @classmethod
    def of(cls, name: str | None, k: float | None = None) -> Kernel:
        """The kernel of a graph built with ``RobustParams(kernel=name, kernel_k=k)``."""
        if name not in ("huber", "cauchy"):
            return cls()
        return cls(name, DEFAULT_ROBUST_K[name] if k is None else float(k))

    def cost(self, r: np.ndarray) -> np.ndarray:
        """Twice the negative log-likelihood of each residual (r^2 when Gaussian)."""
        if self.name == "huber":
            a = np.abs(r)
            return np.where(a <= self.k, r * r, 2.0 * self.k * a - self.k * self.k)
        if self.name == "cauchy":
            return self.k * self.k * np.log1p((r / self.k) ** 2)
        return r * r

    def weight(self, r: np.ndarray) -> np.ndarray:
        """IRLS weight of each residual (what GTSAM's robust linearisation applies)."""
        if self.name == "huber":
            return np.minimum(1.0, self.k / np.maximum(np.abs(r), 1e-300))
        if self.name == "cauchy":
            return 1.0 / (1.0 + (r / self.k) ** 2)
        return np.ones_like(r)


GAUSSIAN = Kernel()


@dataclass(frozen=True)
class PosteriorCheck:
    """What :func:`check_emitter` found around an emitter estimate."""

    excess_m2: np.ndarray | None = None
    """What the posterior's second moment about the estimate exceeds the Hessian's
    covariance by (3, 3, positive semi-definite; trajectories held), or None when nothing
    non-Gaussian was found."""
    sampled: bool = False
    """Whether the posterior was sampled (something non-Gaussian was found)."""
    modes: int = 1
    """Distinct modes within MODE_WINDOW of the estimate, the estimate's own included."""
    better_m: np.ndarray | None = None
    """A mode whose cost is lower than the estimate's by BETTER_GAIN or more, if any."""
    gain: float = 0.0
    """How much lower that mode's cost is (chi-square units)."""
    effective_samples: float = 0.0
    """Effective sample size of the importance sampling (0 when not sampled)."""

    def covariance(self, joint_m2: np.ndarray) -> np.ndarray:
        """The covariance to report: the joint marginal plus the non-Gaussian excess (the
        joint marginal itself when there is none)."""
        return joint_m2 if self.excess_m2 is None else np.asarray(joint_m2) + self.excess_m2


def check_emitter(
    measurements: Sequence[Measurement],
    pose_of: Callable[[int], np.ndarray],
    priors: Sequence[EmitterPrior],
    estimate_m: np.ndarray,
    *,
    kernel: Kernel = GAUSSIAN,
    seed: int = 0,
) -> PosteriorCheck:
    """Check an emitter's posterior around ``estimate_m`` for what a Hessian cannot see.

    Args:
        measurements: the emitter's TDOA and range measurements the solver kept (others are
            ignored), with the sigmas of the graph.
        pose_of: the 4x4 base-frame pose of a pose key at the current estimate (each key is
            asked once; lever arms are applied here).
        priors: the emitter's EmitterPriors.
        estimate_m: the emitter's estimate (3,), base frame.
        kernel: the graph's robust kernel on these measurements (:meth:`Kernel.of`).
        seed: of the importance sampler (results are reproducible).

    Returns:
        A :class:`PosteriorCheck`: ``check.covariance(joint)`` is the covariance to report.
    """
    rows = antenna_rows(measurements, pose_of)
    x0 = np.asarray(estimate_m, dtype=float).reshape(3)
    unchanged = PosteriorCheck()
    if rows.value.size == 0:
        return unchanged
    fdoa = fdoa_rows(measurements, pose_of)
    model = EmitterCost(rows, prior_rows(priors), kernel, fdoa if fdoa.value.size else None)
    # The search starts from the estimate's own conditional mode: the batch's optimum is one
    # already, an online estimate may sit a fraction of a (joint) sigma off it, which is no
    # sign of a non-Gaussian posterior.
    found, cost = model.descend(x0[None], 30)
    xm, c0 = found[0], float(cost[0])
    cond = model.laplace(xm)
    if cond is None or not np.isfinite(c0):
        return unchanged
    info = np.linalg.inv(cond)
    probes, expected = _probes(rows, xm, info, cond)
    rise = model.cost(probes) - c0
    low = probes[rise < expected / HEAVY_FACTOR]
    starts = [low]
    mirrored = mirror(rows, xm)
    if mirrored is not None and _mahalanobis2(mirrored - xm, info) > MODE_SEPARATION**2:
        starts.append(mirrored[None])
    starts_m = np.vstack(starts)
    modes: list[tuple[np.ndarray, float]] = []
    if starts_m.size:
        found, cost = model.descend(starts_m, 30)
        for x, c in sorted(zip(found, cost, strict=True), key=lambda t: t[1]):
            if not np.isfinite(c) or c > c0 + MODE_WINDOW:
                continue
            if _mahalanobis2(x - xm, info) <= MODE_SEPARATION**2:
                continue
            if any(_mahalanobis2(x - m, info) <= MODE_SEPARATION**2 for m, _ in modes):
                continue
            modes.append((x, float(c)))
    better = next(((x, c0 - c) for x, c in modes if c <= c0 - BETTER_GAIN), None)
    if not len(low) and not modes:
        return unchanged
    centres = [(xm, cond)]
    for x, _ in modes:
        local = model.laplace(x)
        centres.append((x, cond if local is None else local))
    centres += [(p, cond) for p in low]
    second, ess = _second_moment(model, x0, c0, centres, seed)
    excess = None
    if second is not None:
        val, vec = np.linalg.eigh(second - cond)
        excess = (vec * np.clip(val, 0.0, None)) @ vec.T
    return PosteriorCheck(
        excess,
        sampled=second is not None,
        modes=1 + len(modes),
        better_m=None if better is None else better[0].copy(),
        gain=0.0 if better is None else float(better[1]),
        effective_samples=ess,
    )


# --------------------------------------------------------------------------- the model


@dataclass(frozen=True)
class EmitterCost:
    """The emitter's conditional cost: its measurement rows (receivers held), its priors
    and the kernel; ``fdoa``: its FDOA rows (log format v1.2), receivers' velocities held
    at their measured values."""

    rows: FitRows
    pri: PriorRows
    kernel: Kernel
    fdoa: FdoaRows | None = None

    def cost(self, e: np.ndarray) -> np.ndarray:
        """Chi-square cost (k,) of emitter positions e (k, 3): measurements plus priors."""
        out = np.empty(len(e))
        for i in range(0, len(e), _CHUNK):
            out[i : i + _CHUNK] = self.kernel.cost(whitened(self.rows, e[i : i + _CHUNK])).sum(1)
            if self.fdoa is not None:
                r_f, _ = fdoa_residuals(self.fdoa, e[i : i + _CHUNK])
                out[i : i + _CHUNK] += self.kernel.cost(r_f).sum(1)
        axes, mean, sig = self.pri
        if axes.size:
            out += np.sum(((e[:, axes] - mean) / sig) ** 2, axis=1)
        return out

    def normal_equations(self, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """IRLS information (k, 3, 3) and gradient (k, 3) (half the cost's) at e (k, 3)."""
        r, J = residuals(self.rows, e)
        wJ = J * self.kernel.weight(r)[..., None]
        H = np.matmul(wJ.transpose(0, 2, 1), J)
        g = np.einsum("km,kmi->ki", r, wJ)
        if self.fdoa is not None:
            r_f, J_f = fdoa_residuals(self.fdoa, e)
            wJ_f = J_f * self.kernel.weight(r_f)[..., None]
            H = H + np.matmul(wJ_f.transpose(0, 2, 1), J_f)
            g = g + np.einsum("km,kmi->ki", r_f, wJ_f)
        axes, mean, sig = self.pri
        for ax, mu, s in zip(axes, mean, sig, strict=True):
            H[:, ax, ax] += 1.0 / s**2
            g[:, ax] += (e[:, ax] - mu) / s**2
        return H, g

    def laplace(self, e: np.ndarray) -> np.ndarray | None:
        """The conditional Laplace covariance at e (3,), or None unless positive definite."""
        H, _ = self.normal_equations(e[None])
        try:
            cov = np.linalg.inv(H[0])
        except np.linalg.LinAlgError:
            return None
        if not np.all(np.isfinite(cov)) or np.linalg.eigvalsh(cov)[0] <= 0.0:
            return None
        return cov

    def descend(self, e: np.ndarray, iterations: int) -> tuple[np.ndarray, np.ndarray]:
        """Levenberg-Marquardt (IRLS) on the cost from every start at once."""
        e = e.copy()
        lam = np.full(len(e), 1e-3)
        cost = self.cost(e)
        for _ in range(iterations):
            H, g = self.normal_equations(e)
            diag = np.einsum("kii->ki", H)
            Hd = H + (lam[:, None] * (diag + 1e-9))[:, :, None] * np.eye(3)[None]
            cand = e - np.linalg.solve(Hd, g[..., None])[..., 0]
            new = self.cost(cand)
            ok = new < cost
            done = ok & (cost - new <= 1e-9 * (1.0 + cost))
            e = np.where(ok[:, None], cand, e)
            cost = np.where(ok, new, cost)
            lam = np.clip(np.where(ok, lam * 0.3, lam * 10.0), 1e-9, 1e9)
            if np.all(done | (lam >= 1e9)):
                break
        return e, cost


# --------------------------------------------------------------------------- the search


def _probes(
    rows: FitRows, x0: np.ndarray, info: np.ndarray, cond: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Probe points around x0 and the cost rise a Gaussian would give at each (d^T H d).

    Directions: the principal axes of the conditional Laplace covariance, the base axes
    (a valley that curves, as the height of a far emitter, rises slowly along z yet steeply
    along every principal axis) and the line of sight from the receivers' centre (range)."""
    _, vec = np.linalg.eigh(cond)
    centre = np.vstack([rows.a, rows.b]).mean(axis=0)
    ray = x0 - centre
    dirs = [vec[:, k] for k in range(3)] + list(np.eye(3))
    if np.linalg.norm(ray) > 1e-6:
        dirs.append(ray / np.linalg.norm(ray))
    pts, expected = [], []
    for d in dirs:
        unit = d / np.sqrt(float(d @ info @ d))  # one sigma of a Gaussian along d
        for s in PROBE_SIGMAS:
            for sign in (1.0, -1.0):
                pts.append(x0 + sign * s * unit)
                expected.append(s * s)
    return np.asarray(pts), np.asarray(expected)


def _mahalanobis2(d: np.ndarray, info: np.ndarray) -> float:
    return float(d @ info @ d)


# --------------------------------------------------------------------------- the sampler


def _second_moment(
    model: EmitterCost,
    x0: np.ndarray,
    c0: float,
    centres: list[tuple[np.ndarray, np.ndarray]],
    seed: int,
) -> tuple[np.ndarray | None, float]:
    """E[(e - x0)(e - x0)^T] under the conditional posterior (c0: the cost at its mode, a
    baseline against overflow), by self-normalised importance
    sampling from an equal mixture of Student-t components (one per centre, scale
    PROPOSAL_SCALE^2 times its covariance), stratified over the components; and the
    effective sample size."""
    rng = np.random.default_rng(seed)
    k = len(centres)
    per = max(SAMPLES // k, 64)
    chol = [np.linalg.cholesky(PROPOSAL_SCALE**2 * c) for _, c in centres]
    draws = []
    for (mu, _), L in zip(centres, chol, strict=True):
        z = rng.standard_normal((per, 3))
        u = rng.chisquare(T_DOF, per) / T_DOF
        draws.append(mu + (z @ L.T) / np.sqrt(u)[:, None])
    x = np.vstack(draws)
    log_q = np.stack([_log_t(x, mu, L) for (mu, _), L in zip(centres, chol, strict=True)], axis=1)
    log_q = np.logaddexp.reduce(log_q, axis=1) - np.log(k)
    log_w = -0.5 * (model.cost(x) - c0) - log_q
    ok = np.isfinite(log_w)
    if not ok.any():
        return None, 0.0
    x, log_w = x[ok], log_w[ok]
    w = np.exp(log_w - log_w.max())
    w /= w.sum()
    d = x - x0
    return (d * w[:, None]).T @ d, float(1.0 / np.sum(w * w))


def _log_t(x: np.ndarray, mu: np.ndarray, L: np.ndarray) -> np.ndarray:
    """Log density of the 3-D Student-t (T_DOF) with location mu and scale L L^T at x (n, 3),
    up to the constant shared by all components."""
    z = np.linalg.solve(L, (x - mu).T)
    q = np.einsum("in,in->n", z, z)
    return -np.sum(np.log(np.diag(L))) - 0.5 * (T_DOF + 3.0) * np.log1p(q / T_DOF)
