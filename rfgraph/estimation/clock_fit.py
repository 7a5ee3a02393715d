"""The clock-aware placement's fit: a window's rows (unplaced and placed emitters') with the
clocked drones' clocks projected out (:mod:`rfgraph.estimation.clock_design`), its costs,
Gauss-Newton terms and robust weights, the grid and joint searches, and the verdict on each
emitter. :mod:`rfgraph.estimation.placement_clocks` drives it.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from rfgraph.config import InitParams
from rfgraph.errors import EstimationError
from rfgraph.estimation.clock_design import ClockDesign, clock_design
from rfgraph.estimation.fit_rows import (
    TDOA_ROW,
    FitRows,
    PriorRows,
    antenna_rows,
    mirror,
    prior_rows,
    residuals,
    residuals_xyz,
)
from rfgraph.estimation.placement import (
    CAUCHY_C,
    RAY_MIN_COST_RISE,
    RAY_SCALES,
    Placement,
    distinct_minima,
    grid_starts,
)
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Measurement

GRID_ITERATIONS, FINE_STARTS, FINE_ITERATIONS, JOINT_ITERATIONS = 10, 6, 30, 30
"""LM iterations of every grid start; the distinct minima kept from them and their further
iterations (as placement.py's two stages); the joint fit's iterations."""


class PlacedEmitter(NamedTuple):
    """An emitter already in the graph: its current position (m, base frame) and its
    measurements (they inform the clocks; the position is held)."""

    position_m: np.ndarray
    measurements: Sequence[Measurement]


@dataclass(frozen=True)
class ClockFit:
    """One drone's clock as the placement fit left it (the knots of the fit).

    The fit carries every clock's prior, so ``offset_m`` is absolute: with no receiver on
    the base clock and no sync to it, its common mode over the drones is only the priors'
    (offsets relative to ``ClockedPlacements.reference`` are what the data observe).

    Attributes:
        knots_s: (K,) knot stamps, s.
        offset_m: (K,) ``c·δ`` at the knots, m.
        rate_m_s: (K,) ``c·β`` at the knots, m/s.
        sigma_offset_m: (K,) sigma of ``offset_m`` given the placed emitters, m.
    """

    knots_s: np.ndarray
    offset_m: np.ndarray
    rate_m_s: np.ndarray
    sigma_offset_m: np.ndarray

    def offset_at(self, t_s: float) -> float:
        """``c·δ(t)`` (m) from the knot at or before ``t_s`` through its rate."""
        k = int(np.clip(np.searchsorted(self.knots_s, t_s, side="right") - 1, 0, None))
        return float(self.offset_m[k] + self.rate_m_s[k] * (t_s - self.knots_s[k]))


@dataclass(frozen=True)
class ClockedFit:
    """The rows of a window (unplaced emitters' and placed ones') with the clocks' design,
    and the QR factor that projects the clocks out.

    With ``y`` the whitened residuals at the clocks' prior mean, the clocks' best fit lowers
    the cost ``|y|² + |rhs|²`` by ``|u|²``, ``u = L⁻¹(awᵀy − priorᵀrhs)`` (``L`` the
    Cholesky factor of their information): :meth:`_u`.
    """

    rows: FitRows
    owner: np.ndarray
    """(m,) per row the index into ``names`` of its emitter; -1 for a placed emitter's row."""
    names: tuple[str, ...]
    fixed_h: np.ndarray
    """(m,) the placed emitters' modelled value on their rows (0 elsewhere)."""
    design: ClockDesign
    aw: np.ndarray
    """(m, n) the clock design whitened by the rows' sigmas."""
    linv: np.ndarray
    """(n, n) ``L⁻¹``, ``L`` the lower Cholesky factor of the clocks' information
    ``awᵀaw + priorᵀprior`` (inverted once: every evaluation applies it)."""
    priors: Mapping[str, PriorRows]
    reference: str | None
    sigma0: np.ndarray
    """(m,) each row's sigma before robust weights (measurement and interpolation), m;
    ``rows.sigma`` is it divided by the square root of the row's Cauchy weight."""

    @staticmethod
    def build(held, todo, placed, pose_of, clocked, clock_of, syncs, priors) -> ClockedFit | None:
        ms: list[Measurement] = []
        owner: list[int] = []
        fixed: list[np.ndarray | None] = []
        for i, e in enumerate(todo):
            for m in _usable(held[e]):
                ms.append(m)
                owner.append(i)
                fixed.append(None)
        for pe in placed.values():
            for m in _usable(pe.measurements):
                ms.append(m)
                owner.append(-1)
                fixed.append(np.asarray(pe.position_m, dtype=float))
        if not ms:
            return None
        receivers = [_receivers(m) for m in ms]
        design = clock_design(np.array([m.stamp for m in ms]), receivers, clocked, clock_of, syncs)
        if design is None:
            return None
        rows = antenna_rows(ms, pose_of)
        sigma = np.sqrt(rows.sigma**2 + design.extra_var_m2)
        rows = FitRows(rows.kind, rows.a, rows.b, rows.value, sigma)
        fixed_h = np.zeros(len(ms))
        for j, pos in enumerate(fixed):
            if pos is not None:
                fixed_h[j] = _model(rows, j, pos)
        on_base = sorted({d for pair in receivers for d in pair if d} - set(clocked))
        reference = on_base[0] if on_base else design.drones[0]
        pri = {e: prior_rows(priors.get(e, [])) for e in todo}
        aw, linv = _factor(rows, design)
        return ClockedFit(
            rows, np.asarray(owner), tuple(todo), fixed_h, design, aw, linv, pri, reference, sigma
        )

    def restricted(self, keep: Sequence[str], rows_per_emitter: int | None = None) -> ClockedFit:
        """The fit of the placed emitters and ``keep`` alone (a new projection), with at
        most ``rows_per_emitter`` rows of each (evenly spread) if given."""
        idx = [self.names.index(e) for e in keep]
        mask = (self.owner == -1) | np.isin(self.owner, idx)
        if rows_per_emitter is not None:
            mask &= _thinned(self.owner, rows_per_emitter)
        remap = {old: new for new, old in enumerate(idx)} | {-1: -1}
        rows = FitRows(*(getattr(self.rows, f)[mask] for f in ("kind", "a", "b", "value", "sigma")))
        d = self.design
        design = ClockDesign(
            d.drones, d.knots_s, d.design[mask], d.extra_var_m2[mask], d.prior, d.prior_rhs
        )
        owner = np.array([remap[o] for o in self.owner[mask]], dtype=int)
        aw, linv = _factor(rows, design)
        return ClockedFit(
            rows,
            owner,
            tuple(keep),
            self.fixed_h[mask],
            design,
            aw,
            linv,
            self.priors,
            self.reference,
            self.sigma0[mask],
        )

    def reweighted(self, pos: Mapping[str, np.ndarray]) -> ClockedFit:
        """The fit with Cauchy weights from its residuals at ``pos`` (clocks re-fitted), as
        placement.py's IRLS: a late multipath arrival then barely pulls the emitters or the
        clocks. Rows of emitters missing from ``pos`` get weight 1."""
        y = self._y(pos)
        r = (y + self.aw @ self._theta(y)) * self.rows.sigma / self.sigma0
        w = 1.0 / (1.0 + (r / CAUCHY_C) ** 2)
        free = ~np.isin(self.owner, [i for i, e in enumerate(self.names) if e in pos])
        w[free & (self.owner != -1)] = 1.0
        return self._with_sigma(self.sigma0 / np.sqrt(w))

    def robust_cost(self, pos: Mapping[str, np.ndarray]) -> float:
        """The Cauchy cost of the rows (in their unweighted sigmas) at ``pos``, the clocks
        fitted with this fit's weights: to compare two IRLS outcomes."""
        y = self._y(pos)
        r = (y + self.aw @ self._theta(y)) * self.rows.sigma / self.sigma0
        return float(np.sum(CAUCHY_C**2 * np.log1p((r / CAUCHY_C) ** 2)))

    def unweighted(self, e: str) -> ClockedFit:
        """The fit with emitter ``e``'s rows at weight 1 (the others' weights kept): a grid
        search of ``e`` must not inherit weights from where ``e`` was."""
        sigma = np.where(self.owner == self.names.index(e), self.sigma0, self.rows.sigma)
        return self._with_sigma(sigma)

    def _with_sigma(self, sigma: np.ndarray) -> ClockedFit:
        rows = FitRows(self.rows.kind, self.rows.a, self.rows.b, self.rows.value, sigma)
        aw, linv = _factor(rows, self.design)
        return replace(self, rows=rows, aw=aw, linv=linv)

    # -- residuals -------------------------------------------------------------------------

    def _y(self, pos: Mapping[str, np.ndarray]) -> np.ndarray:
        """The whitened measurement residuals at emitter positions with the clocks at zero;
        emitters without a position contribute 0 rows."""
        m = self.rows.value.size
        h = self.fixed_h.copy()
        for i, e in enumerate(self.names):
            sel = self.owner == i
            if e in pos and sel.any():
                h[sel] = _model_rows(self.rows, sel, pos[e])
        y = np.zeros(m)
        known = (self.owner == -1) | np.isin(
            self.owner, [i for i, e in enumerate(self.names) if e in pos]
        )
        y[known] = (h[known] - self.rows.value[known]) / self.rows.sigma[known]
        return y

    def _u(self, y: np.ndarray) -> np.ndarray:
        """``L⁻¹(awᵀy − priorᵀrhs)`` for residual vectors y (..., m): (..., n)."""
        b = y @ self.aw - self.design.prior.T @ self.design.prior_rhs
        return b @ self.linv.T

    @property
    def _rhs2(self) -> float:
        return float(self.design.prior_rhs @ self.design.prior_rhs)

    def grid(
        self,
        e: str,
        pos: Mapping[str, np.ndarray],
        p: InitParams,
        extra: Sequence[np.ndarray] = (),
        coarse: ClockedFit | None = None,
    ) -> tuple[np.ndarray, list[float], list[np.ndarray]]:
        """Emitter ``e`` from a grid of starts (and ``extra``), the others held at ``pos``:
        the best minimum, the costs of its distinct rivals (above it) and their positions. The
        grid's first iterations run on ``coarse`` (the same fit on fewer rows) if given."""
        c = coarse or self
        starts = c._starts(e, p, extra)
        x, cost = _lm(c._grid_terms(e, pos), starts, GRID_ITERATIONS)
        keep = [i for i, _ in distinct_minima(x, cost)[:FINE_STARTS]]
        x, cost = _lm(self._grid_terms(e, pos), x[keep], FINE_ITERATIONS)
        minima = distinct_minima(x, cost)
        if not minima:
            return np.full(3, np.nan), [], []
        best_i, best_c = minima[0]
        rest = minima[1:]
        return x[best_i].copy(), [c - best_c for _, c in rest], [x[i].copy() for i, _ in rest]

    def _starts(self, e: str, p: InitParams, extra: Sequence[np.ndarray]) -> np.ndarray:
        rows_e = _rows_of(self.rows, self.owner == self.names.index(e))
        starts = grid_starts(rows_e, self.priors[e], p)
        mirrored = [mirror(rows_e, x) for x in extra]
        return np.vstack([starts, *extra, *[m for m in mirrored if m is not None]])

    def _grid_terms(self, e: str, pos: Mapping[str, np.ndarray]):
        """The projected cost of emitter ``e`` alone (the others held at ``pos``) as
        :func:`_lm` takes it, for many positions at once."""
        i = self.names.index(e)
        sel = self.owner == i
        rows_e = _rows_of(self.rows, sel)
        others = {k: v for k, v in pos.items() if k != e}
        y0 = self._y(others)  # rows of e are 0 here
        qe = self.aw[sel] @ self.linv.T  # (m_e, n): row j is L⁻¹ a_j
        c0 = self._u(y0)
        base = float(y0 @ y0) + self._rhs2
        pri = self.priors[e]

        def evaluate(x: np.ndarray, jac: bool):
            r, jx, jy, jz = residuals_xyz(rows_e, x)  # (k, m_e) each
            qy = c0[None, :] + r @ qe  # (k, n)
            cost = base + np.sum(r * r, axis=1) - np.sum(qy * qy, axis=1)
            cost = cost + _prior_cost(pri, x)
            if not jac:
                return cost, None, None
            J = np.stack([jx, jy, jz], axis=1)  # (k, 3, m_e)
            G = J @ qe  # (k, 3, n)
            H = J @ J.transpose(0, 2, 1) - G @ G.transpose(0, 2, 1)
            g = np.einsum("kcm,km->kc", J, r) - np.einsum("kcn,kn->kc", G, qy)
            H, g = _prior_normal(pri, x, H, g)
            return cost, H, g

        return evaluate

    def joint(self, pos: Mapping[str, np.ndarray], iterations: int) -> dict[str, np.ndarray]:
        """All of ``names`` together by LM on the projected cost, from ``pos``."""
        names = list(self.names)
        x = np.concatenate([pos[e] for e in names])[None, :]

        def evaluate(xk: np.ndarray, jac: bool):
            out_c, out_H, out_g = [], [], []
            for v in xk:
                c, H, g = self._joint_terms(dict(zip(names, v.reshape(-1, 3), strict=True)), jac)
                out_c.append(c)
                out_H.append(H)
                out_g.append(g)
            if not jac:
                return np.array(out_c), None, None
            return np.array(out_c), np.array(out_H), np.array(out_g)

        x, _ = _lm(evaluate, x, iterations)
        return dict(zip(names, x[0].reshape(-1, 3).copy(), strict=True))

    def cost(self, pos: Mapping[str, np.ndarray]) -> float:
        """The projected cost at emitter positions ``pos`` (every one of ``names``)."""
        return float(self._joint_terms(pos, False)[0])

    def mirrored(self, e: str, x: np.ndarray) -> np.ndarray | None:
        """``x`` reflected in the plane of emitter ``e``'s receivers (None: no plane)."""
        return mirror(_rows_of(self.rows, self.owner == self.names.index(e)), x)

    def _joint_terms(self, pos: Mapping[str, np.ndarray], jac: bool):
        y = self._y(pos)
        u = self._u(y)
        cost = float(y @ y + self._rhs2 - u @ u)
        cost += sum(float(_prior_cost(self.priors[e], pos[e][None])[0]) for e in self.names)
        if not jac:
            return cost, None, None
        J = self._jacobian(pos)  # (m, 3U)
        G = (J.T @ self.aw) @ self.linv.T  # (3U, n): rows L⁻¹ awᵀ J[:, i]
        H = J.T @ J - G @ G.T
        g = J.T @ y - G @ u
        for i, e in enumerate(self.names):
            sl = slice(3 * i, 3 * i + 3)
            Hi, gi = _prior_normal(self.priors[e], pos[e][None], H[None, sl, sl], g[None, sl])
            H[sl, sl], g[sl] = Hi[0], gi[0]
        return cost, H, g

    def _jacobian(self, pos: Mapping[str, np.ndarray]) -> np.ndarray:
        J = np.zeros((self.rows.value.size, 3 * len(self.names)))
        for i, e in enumerate(self.names):
            sel = self.owner == i
            if sel.any():
                _, Je = residuals(_rows_of(self.rows, sel), pos[e][None])
                J[sel, 3 * i : 3 * i + 3] = Je[0]
        return J

    # -- verdicts --------------------------------------------------------------------------

    def judge(self, pos, rivals, p: InitParams, *, force: bool) -> dict[str, Placement]:
        """Each emitter's Placement from the joint information with the clocks projected
        out (their marginal), its ray check and its rivals."""
        _, H, _ = self._joint_terms(pos, True)
        try:
            cov = np.linalg.inv(H)
        except np.linalg.LinAlgError:
            cov = np.full(H.shape, np.inf)
        out: dict[str, Placement] = {}
        for i, e in enumerate(self.names):
            block = cov[3 * i : 3 * i + 3, 3 * i : 3 * i + 3]
            own = self._own_cost(pos, e)
            # A fit worse than its sigmas say (receivers off by their drift, a multipath
            # arrival) is as uncertain as its scatter: sigma scaled by sqrt(cost / dof).
            dof = max(int(np.sum(self.owner == i)) - 3, 1)
            sigma = _max_sigma(block) * float(np.sqrt(max(own / dof, 1.0)))
            close = [c for c in rivals.get(e, []) if c < (p.ambiguity_ratio - 1.0) * own + 1.0]
            if not np.isfinite(sigma):
                out[e] = Placement(
                    None, np.inf, "geometry and the receiver clocks leave the emitter unconstrained"
                )
            elif sigma > p.max_sigma_m:
                known = _max_sigma(np.linalg.inv(self._known_clock_info(pos, e)))
                why = (
                    f"cannot be told apart from the receiver clock biases (sigma {sigma:.0f} m "
                    f"with the clocks estimated, {known:.0f} m were they known): one emitter "
                    "without syncs, or too short a window"
                    if known <= p.max_sigma_m
                    else f"poorly constrained (sigma {sigma:.0f} m)"
                )
                out[e] = Placement(None, sigma, why)
            elif not self._range_resolved(pos, e):
                why = (
                    "cannot be told apart from the receiver clock biases (its range is "
                    "resolved were the clocks known, not with them estimated): one emitter "
                    "without syncs, or too short a window"
                    if self._range_resolved(pos, e, clocks_free=False)
                    else "range not resolved (receivers too close together for its distance)"
                )
                out[e] = Placement(None, sigma, why)
            elif close and not force:
                out[e] = Placement(
                    None,
                    sigma,
                    "ambiguous: mirror solutions fit equally well (with the clocks estimated)",
                    hypotheses=1 + len(close),
                )
            else:
                out[e] = Placement(pos[e].copy(), sigma, "", hypotheses=1 + len(close))
        return out

    def _own_cost(self, pos, e: str) -> float:
        """Emitter ``e``'s share of the projected cost (its rows' squared residuals)."""
        y = self._y(pos)
        theta = self._theta(y)
        rhat = y + self.aw @ theta
        sel = self.owner == self.names.index(e)
        return float(np.sum(rhat[sel] ** 2))

    def _theta(self, y: np.ndarray) -> np.ndarray:
        """The clocks' best fit (knot values, m and m/s) to residuals y."""
        return -self.linv.T @ self._u(y)

    def _known_clock_info(self, pos, e: str) -> np.ndarray:
        sel = self.owner == self.names.index(e)
        _, J = residuals(_rows_of(self.rows, sel), pos[e][None])
        H, _ = _prior_normal(self.priors[e], pos[e][None], (J[0].T @ J[0])[None], np.zeros((1, 3)))
        return H[0] + 1e-12 * np.eye(3)

    def _range_resolved(self, pos, e: str, *, clocks_free: bool = True) -> bool:
        """Whether moving ``e`` along its line of sight (placement.py's ray check) raises
        the cost by RAY_MIN_COST_RISE at every probe: with the clocks re-fitted at each
        probe, or held at their fit (``clocks_free=False``: as if they were known)."""
        sel = self.owner == self.names.index(e)
        rows_e = _rows_of(self.rows, sel)
        centre = np.vstack([rows_e.a, rows_e.b]).mean(axis=0)
        ray = pos[e] - centre
        if np.linalg.norm(ray) < 1e-6:
            return True
        theta = self._theta(self._y(pos))

        def cost(at: Mapping[str, np.ndarray]) -> float:
            if clocks_free:
                return self.cost(at)
            r = self._y(at) + self.aw @ theta
            return float(r @ r)

        best = cost(pos)
        for s in RAY_SCALES:
            probe = dict(pos)
            probe[e] = centre + s * ray
            if cost(probe) - best <= RAY_MIN_COST_RISE:
                return False
        return True

    def clocks(self, pos: Mapping[str, np.ndarray]) -> dict[str, ClockFit]:
        """The clocks' best fit at the emitter positions, per drone, with sigmas."""
        theta = self._theta(self._y(pos))
        var = np.sum(self.linv * self.linv, axis=0)  # diag of (L Lᵀ)⁻¹ = L⁻ᵀ L⁻¹
        d = self.design
        K = d.knots_s.size
        out = {}
        for drone in d.drones:
            c = d.column(drone, 0)
            out[drone] = ClockFit(
                d.knots_s.copy(),
                theta[c : c + 2 * K : 2].copy(),
                theta[c + 1 : c + 2 * K : 2].copy(),
                np.sqrt(var[c : c + 2 * K : 2]),
            )
        return out


def _thinned(owner: np.ndarray, n: int) -> np.ndarray:
    """A mask keeping at most n rows (evenly spread) of each owner."""
    keep = np.zeros(owner.size, dtype=bool)
    for o in np.unique(owner):
        idx = np.flatnonzero(owner == o)
        keep[idx[np.linspace(0, idx.size - 1, min(n, idx.size)).round().astype(int)]] = True
    return keep


def _usable(ms: Sequence[Measurement]) -> list[Measurement]:
    return [m for m in ms if m.kind in (MeasurementKind.TDOA, MeasurementKind.RANGE)]


def _receivers(m: Measurement) -> tuple[str, str | None]:
    if m.kind == MeasurementKind.TDOA:
        if "receiver_a" not in m.ids or "receiver_b" not in m.ids:
            raise EstimationError(
                f"TDOA of emitter {m.emitter} at {m.stamp:g} s names no receivers (ids "
                f"{sorted(m.ids)}): a clocked placement needs receiver_a and receiver_b"
            )
        return m.ids["receiver_a"], m.ids["receiver_b"]
    return m.ids.get("drone", ""), None


def _factor(rows: FitRows, design: ClockDesign) -> tuple[np.ndarray, np.ndarray]:
    """The whitened clock design and ``L⁻¹`` of the clocks' information ``L Lᵀ``."""
    aw = design.design / rows.sigma[:, None]
    info = aw.T @ aw + design.prior.T @ design.prior
    L = np.linalg.cholesky(info)
    return aw, np.linalg.solve(L, np.eye(L.shape[0]))


def _rows_of(rows: FitRows, sel: np.ndarray) -> FitRows:
    return FitRows(rows.kind[sel], rows.a[sel], rows.b[sel], rows.value[sel], rows.sigma[sel])


def _model_rows(rows: FitRows, sel: np.ndarray, e: np.ndarray) -> np.ndarray:
    """The modelled geometric value (m) of the rows ``sel`` for an emitter at ``e``."""
    na = np.linalg.norm(e - rows.a[sel], axis=1)
    nb = np.linalg.norm(e - rows.b[sel], axis=1)
    return na - (rows.kind[sel] == TDOA_ROW) * nb


def _model(rows: FitRows, j: int, e: np.ndarray) -> float:
    sel = np.zeros(rows.value.size, dtype=bool)
    sel[j] = True
    return float(_model_rows(rows, sel, e)[0])


def _prior_cost(pri: PriorRows, x: np.ndarray) -> np.ndarray:
    if not pri.axes.size:
        return np.zeros(len(x))
    return np.sum(((x[:, pri.axes] - pri.mean) / pri.sigma) ** 2, axis=1)


def _prior_normal(pri: PriorRows, x: np.ndarray, H: np.ndarray, g: np.ndarray):
    H, g = H.copy(), g.copy()
    for ax, mu, s in zip(pri.axes, pri.mean, pri.sigma, strict=True):
        H[:, ax, ax] += 1.0 / s**2
        g[:, ax] += (x[:, ax] - mu) / s**2
    return H, g


def _max_sigma(cov: np.ndarray) -> float:
    if not np.all(np.isfinite(cov)):
        return np.inf
    ev = np.linalg.eigvalsh(0.5 * (cov + cov.T))
    return float(np.sqrt(ev.max())) if ev.min() > 0 else np.inf


def _lm(evaluate, x: np.ndarray, iterations: int) -> tuple[np.ndarray, np.ndarray]:
    """Levenberg-Marquardt of k starts at once: ``evaluate(x, jac)`` gives the costs (k,)
    and, with ``jac``, the Gauss-Newton normal matrices (k, d, d) and gradients (k, d)."""
    lam = np.full(len(x), 1e-3)
    cost, H, g = evaluate(x, True)
    d = x.shape[1]
    for _ in range(iterations):
        diag = np.einsum("kii->ki", H)
        Hd = H + (lam[:, None] * (np.abs(diag) + 1e-9))[:, :, None] * np.eye(d)[None]
        try:
            step = -np.linalg.solve(Hd, g[..., None])[..., 0]
        except np.linalg.LinAlgError:
            break
        cand = x + step
        new_cost, _, _ = evaluate(cand, False)
        ok = np.isfinite(new_cost) & (new_cost < cost)
        if not ok.any() and np.all(lam >= 1e8):
            break
        x = np.where(ok[:, None], cand, x)
        lam = np.clip(np.where(ok, lam * 0.3, lam * 10.0), 1e-9, 1e9)
        if ok.any():
            cost, H, g = evaluate(x, True)
    return x, cost
