"""An emitter's fit rows: its TDOA and range measurements with the receivers held where the
current estimate puts them, as arrays, and their whitened residuals and Jacobians at candidate
emitter positions (many at once). Shared by the placement fit and the posterior check.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Measurement
from rfgraph.model import EmitterPrior

TDOA_ROW, RANGE_ROW = 0, 1
"""Values of :attr:`FitRows.kind`."""


@dataclass(frozen=True)
class FitRows:
    """One row per measurement: antenna positions ``a`` and ``b`` (m, base frame), value and
    sigma (m). A TDOA row measures ``|e - a| - |e - b|``, a range row ``|e - a|``."""

    kind: np.ndarray
    """(m,) :data:`TDOA_ROW` or :data:`RANGE_ROW`."""
    a: np.ndarray
    """(m, 3)"""
    b: np.ndarray
    """(m, 3); equal to ``a`` for ranges (unused)."""
    value: np.ndarray
    sigma: np.ndarray

    def subsample(self, n: int) -> FitRows:
        """At most n rows, evenly spread over the list (a fit needs geometry, not volume)."""
        m = self.value.size
        if m <= n:
            return self
        i = np.linspace(0, m - 1, n).round().astype(int)
        return FitRows(self.kind[i], self.a[i], self.b[i], self.value[i], self.sigma[i])


class PriorRows(NamedTuple):
    """The axes an emitter's priors fix, with their means and sigmas (m)."""

    axes: np.ndarray
    mean: np.ndarray
    sigma: np.ndarray


def antenna_rows(
    measurements: Sequence[Measurement], pose_of: Callable[[int], np.ndarray]
) -> FitRows:
    """The fit rows of the TDOA and range measurements (antenna positions a, b, values,
    sigmas; others are skipped), ``pose_of(key)`` giving a receiver's 4x4 ``base_T_body``:
    each pose fetched once and every lever arm applied in one product (sparse keyframes put
    ~5 measurements on a keyframe, each with its own lever arm)."""
    kinds, keys, levers, value, sigma = [], [], [], [], []
    zero = (0.0, 0.0, 0.0)
    for m in measurements:
        if m.kind != MeasurementKind.TDOA and m.kind != MeasurementKind.RANGE:
            continue
        la = (m.levers[0] if m.levers else None) or zero
        if m.kind == MeasurementKind.TDOA:
            lb = (m.levers[1] if m.levers else None) or zero
            keys.append((m.pose_keys[0], m.pose_keys[1]))
        else:
            lb = la
            keys.append((m.pose_keys[0], m.pose_keys[0]))
        kinds.append(TDOA_ROW if m.kind == MeasurementKind.TDOA else RANGE_ROW)
        levers.append((la, lb))
        value.append(m.value)
        sigma.append(m.sigma_m)
    if not kinds:
        z = np.zeros((0, 3))
        return FitRows(np.zeros(0, dtype=int), z, z, np.zeros(0), np.zeros(0))
    unique = sorted({k for pair in keys for k in pair})
    where = {k: i for i, k in enumerate(unique)}
    T = np.array([np.asarray(pose_of(k), dtype=float) for k in unique]).reshape(-1, 4, 4)
    idx = np.array([[where[a], where[b]] for a, b in keys])
    lev = np.asarray(levers, dtype=float)  # (m, 2, 3)
    a = np.einsum("mij,mj->mi", T[idx[:, 0], :3, :3], lev[:, 0]) + T[idx[:, 0], :3, 3]
    b = np.einsum("mij,mj->mi", T[idx[:, 1], :3, :3], lev[:, 1]) + T[idx[:, 1], :3, 3]
    return FitRows(np.asarray(kinds), a, b, np.asarray(value), np.asarray(sigma))


def prior_rows(priors: Sequence[EmitterPrior]) -> PriorRows:
    """The non-null axes of an emitter's priors."""
    axes, mean, sig = [], [], []
    for p in priors:
        for i, s in enumerate(p.sigma_m):
            if s is not None:
                axes.append(i)
                mean.append(p.base_p_emitter_m[i])
                sig.append(s)
    return PriorRows(np.asarray(axes, dtype=int), np.asarray(mean), np.asarray(sig))


def residuals_xyz(rows: FitRows, e: np.ndarray) -> tuple[np.ndarray, ...]:
    """Whitened residuals (k, m) at emitter positions e (k, 3) and their Jacobians, one
    (k, m) array per coordinate: about twice as fast as on (k, m, 3) arrays, and the
    placement's descent (an online update's costliest optional work) is mostly this."""
    w = 1.0 / rows.sigma
    t = (rows.kind == TDOA_ROW) * w  # a range row has b = a and no second term
    ex, ey, ez = e[:, 0:1], e[:, 1:2], e[:, 2:3]
    a, b = rows.a, rows.b
    dax, day, daz = ex - a[:, 0], ey - a[:, 1], ez - a[:, 2]
    dbx, dby, dbz = ex - b[:, 0], ey - b[:, 1], ez - b[:, 2]
    na = np.maximum(np.sqrt(dax * dax + day * day + daz * daz), 1e-9)
    nb = np.maximum(np.sqrt(dbx * dbx + dby * dby + dbz * dbz), 1e-9)
    r = (na - rows.value) * w - t * nb
    fa, fb = w / na, t / nb
    return r, dax * fa - dbx * fb, day * fa - dby * fb, daz * fa - dbz * fb


def residuals(rows: FitRows, e: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Whitened residuals (k, m) and Jacobians (k, m, 3) at emitter positions e (k, 3)."""
    r, jx, jy, jz = residuals_xyz(rows, e)
    return r, np.stack([jx, jy, jz], axis=-1)


def whitened(rows: FitRows, e: np.ndarray) -> np.ndarray:
    """The residuals of :func:`residuals` alone (k, m): costs need no Jacobian."""
    ex, ey, ez = e[:, 0:1], e[:, 1:2], e[:, 2:3]
    a = rows.a
    dx, dy, dz = ex - a[:, 0], ey - a[:, 1], ez - a[:, 2]
    n = np.maximum(np.sqrt(dx * dx + dy * dy + dz * dz), 1e-9)
    tdoa = rows.kind == TDOA_ROW
    if tdoa.any():
        b = rows.b
        dx, dy, dz = ex - b[:, 0], ey - b[:, 1], ez - b[:, 2]
        n = n - tdoa * np.maximum(np.sqrt(dx * dx + dy * dy + dz * dz), 1e-9)
    return (n - rows.value) / rows.sigma


def mirror(rows: FitRows, x0: np.ndarray) -> np.ndarray | None:
    """The reflection of x0 in the plane the receivers lie closest to (least squares over
    the antenna positions of the rows; None if they are a point or a line)."""
    pts = np.vstack([rows.a, rows.b])
    if len(pts) < 3:
        return None
    centre = pts.mean(axis=0)
    _, sv, vt = np.linalg.svd(pts - centre, full_matrices=False)
    if len(sv) < 2 or sv[1] <= 1e-6 * max(sv[0], 1e-12):
        return None
    n = vt[-1]
    return x0 - 2.0 * float((x0 - centre) @ n) * n
