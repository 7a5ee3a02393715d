"""The final graph of a batch solve as whitened linear rows, each with its noise group.

The rows are linearised at the solve's values with the stated sigmas and without the robust
kernel (the calibration needs the Gaussian residuals; its own gate stands in for the
kernel). A pseudo-range TDOA's two rows share an offset variable that nothing else touches:
it is eliminated here (the rows projected on the complement of its column), which leaves one
row, exactly the pair residual over its sigma, and keeps the dense normal matrix of
:mod:`.vce` free of one column per TDOA. Rows the batch's gate rejected are kept, marked:
the calibration gates again in the calibrated units.

A measurement between sparse keyframes (:mod:`rfgraph.graph.keyframes`) has a composed
sigma: its own, plus the variance the odometry from the keyframe to its stamp adds (position,
and rotation times the lever squared, per drone). Each such row keeps the parts of its
variance (:attr:`Rows.parts_group`, :attr:`Rows.parts_fraction`): its own group's, and the
odometry translation and rotation groups' of each drone, exactly as a re-solve with scaled
records composes them again. A row whose whole sigma were scaled by its own group's factor
would be fitted with a model no re-solve applies (and the odometry's share of it credited to
the range or altitude group).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, cast

import gtsam
import numpy as np
from scipy import sparse

from rfgraph.estimation.calibration.groups import (
    ODOMETRY_ROTATION,
    ODOMETRY_TRANSLATION,
    measurement_groups,
)
from rfgraph.graph.assembler import FACTORS, is_emitter_key, is_offset_key
from rfgraph.graph.builders import Robust
from rfgraph.graph.builders.tdoa import PSEUDORANGE
from rfgraph.graph.kinds import GATED_KINDS, MeasurementKind

_REBUILT = frozenset(
    {
        MeasurementKind.TDOA,
        MeasurementKind.RANGE,
        MeasurementKind.PEER_RANGE,
        MeasurementKind.ALTITUDE,
    }
)
"""Kinds whose factor may carry a robust kernel: rebuilt without it for the linearisation."""
_PLAIN = Robust(None, None)


@dataclass(frozen=True)
class Rows:
    """Whitened rows ``e(dx) = A dx - b`` (stated sigmas) of a graph at its values."""

    A: sparse.csr_matrix
    """(m, n) whitened Jacobian; columns are the non-offset variables' tangent coordinates."""
    b: np.ndarray
    """(m,) so that the whitened residual at the linearisation point is ``-b``."""
    group: np.ndarray
    """(m,) int: index into :attr:`groups`, or -1 for a row kept at its stated sigma."""
    groups: tuple[str, ...]
    gated: np.ndarray
    """(m,) bool: the row is of a kind the outlier gate judges (TDOA, ranges)."""
    rejected: np.ndarray
    """(m,) bool: the batch's gate had rejected the row's measurement."""
    dense_columns: np.ndarray | None = None
    """(n,) bool: the columns of variables many rows touch (emitters), kept out of the band
    of :mod:`.normal`; None: none."""
    parts_group: np.ndarray | None = None
    """(m, k) int: the groups whose variances make up each row's (index into :attr:`groups`,
    -1: a part kept at its sigma, or padding); None: each row is all of :attr:`group`."""
    parts_fraction: np.ndarray | None = None
    """(m, k): each part's share of the row's variance at the rows' sigmas (a row's shares
    add up to 1; padding 0)."""

    offset_messages: np.ndarray | None = None
    """(m,) int: how many odometry messages the offset from its keyframe to its stamp spans
    (0: at its keyframe, or no offset); None: all 0."""

    def parts(self) -> tuple[np.ndarray, np.ndarray]:
        """:attr:`parts_group` and :attr:`parts_fraction`, one part per row when None."""
        if self.parts_group is None or self.parts_fraction is None:
            return self.group[:, None], np.ones((len(self.group), 1))
        return self.parts_group, self.parts_fraction


def whitened_rows(state: Any) -> Rows:
    """The rows of a batch's final graph state (what ``smooth(final_graph=...)`` hands over:
    ``factors``, ``rejected``, ``values``, ``asm``)."""
    values: gtsam.Values = state.values
    dims = values.dims()
    columns: dict[int, int] = {}
    dense: list[bool] = []
    n = 0
    for key in sorted(dims):
        if not is_offset_key(key):
            columns[key] = n
            n += dims[key]
            dense.extend([is_emitter_key(key)] * dims[key])
    data: list[np.ndarray] = []
    cols: list[np.ndarray] = []
    rows_of: list[np.ndarray] = []
    bs: list[np.ndarray] = []
    group_names: dict[str, int] = {}
    group: list[int] = []
    gated: list[bool] = []
    rejected: list[bool] = []
    parts: list[list[tuple[int, float]]] = []
    spans: list[int] = []
    m_rows = 0
    for i, (factor, m) in enumerate(state.factors):
        keys, A, b = _linearised(_plain_factor(factor, m, state.asm), values, dims)
        informative = np.any(A != 0.0, axis=1) | (b != 0.0)
        if not informative.all():  # an infinite sigma whitens to a zero row (altitude: x, y)
            A, b = A[informative], b[informative]
        if A.shape[0] == 0:
            continue
        names = measurement_groups(m)
        if len(names) != A.shape[0]:
            names = (None,) * A.shape[0]
        local = np.concatenate([np.arange(columns[k], columns[k] + dims[k]) for k in keys])
        r, c = np.nonzero(A)
        data.append(A[r, c])
        cols.append(local[c])
        rows_of.append(r + m_rows)
        bs.append(b)
        m_rows += A.shape[0]
        for name in names:
            group.append(-1 if name is None else group_names.setdefault(name, len(group_names)))
        composed = _composed(m, state.asm) if len(names) == 1 and names[0] is not None else None
        if composed is None:
            parts.extend([[(group[-1], 1.0)]] * A.shape[0])
            spans.extend([0] * A.shape[0])
        else:
            spans.append(composed[2])
            parts.append(
                [(group[-1], composed[0])]
                + [(group_names.setdefault(g, len(group_names)), f) for g, f in composed[1]]
            )
        gated.extend([m.kind in GATED_KINDS] * A.shape[0])
        rejected.extend([i in state.rejected] * A.shape[0])
    matrix = sparse.csr_matrix(
        (
            np.concatenate(data) if data else np.zeros(0),
            (
                np.concatenate(rows_of) if rows_of else np.zeros(0, int),
                np.concatenate(cols) if cols else np.zeros(0, int),
            ),
        ),
        shape=(m_rows, n),
    )
    width = max((len(p) for p in parts), default=1)
    parts_group = np.full((m_rows, width), -1, dtype=int)
    parts_fraction = np.zeros((m_rows, width))
    for i, row_parts in enumerate(parts):
        for j, (g, f) in enumerate(row_parts):
            parts_group[i, j], parts_fraction[i, j] = g, f
    return Rows(
        matrix,
        np.concatenate(bs) if bs else np.zeros(0),
        np.asarray(group, dtype=int),
        tuple(group_names),
        np.asarray(gated, dtype=bool),
        np.asarray(rejected, dtype=bool),
        np.asarray(dense, dtype=bool),
        None if width == 1 else parts_group,
        None if width == 1 else parts_fraction,
        np.asarray(spans, dtype=int),
    )


_DRONE_IDS = {
    MeasurementKind.TDOA: ("receiver_a", "receiver_b"),
    MeasurementKind.RANGE: ("drone",),
    MeasurementKind.PEER_RANGE: ("drone", "peer"),
    MeasurementKind.ALTITUDE: ("drone",),
}


def _composed(m: Any, asm: Any) -> tuple[float, list[tuple[str, float]], int] | None:
    """The shares of a measurement's variance (``m.sigma_m`` squared): its own, and the
    odometry groups' that the keyframes added between keyframe and stamp (what
    ``SparseKeyframes.attach`` summed: per drone the largest position variance, plus the
    largest rotation variance times the lever squared), and the most odometry messages an
    offset spans; None: all its own."""
    fields = _DRONE_IDS.get(m.kind)
    total = float(m.sigma_m) ** 2
    if fields is None or not total > 0.0 or not hasattr(asm, "keyframes"):
        return None
    levers = m.levers or (None,) * len(fields)
    odometry: list[tuple[str, float]] = []
    added = 0.0
    spanned = 0
    for name, lever in zip(fields, levers, strict=False):
        drone = m.ids.get(name)
        track = asm.tracks.get(drone) if drone is not None else None
        at = None if track is None else asm.keyframes.offset_variance_at(track, m.stamp)
        if at is None:
            continue
        spanned = max(spanned, at[1])
        rx, ry, rz, px, py, pz = at[0].tolist()
        pos = max(px, py, pz)
        rot = 0.0
        if lever is not None:
            x, y, z = lever
            rot = max(rx, ry, rz) * (x * x + y * y + z * z)
        shares = ((f"{ODOMETRY_TRANSLATION}/{drone}", pos), (f"{ODOMETRY_ROTATION}/{drone}", rot))
        for g, v in shares:
            if v > 0.0:
                odometry.append((g, v / total))
                added += v
    if not odometry:
        return None
    own = max(total - added, 0.0) / total
    return own, odometry, spanned


def _plain_factor(factor: Any, m: Any, asm: Any) -> Any:
    if m.kind not in _REBUILT:
        return factor
    ek = None if m.emitter is None else asm.emitter_key_of(m.emitter)
    if m.kind == MeasurementKind.TDOA:  # a TDOA has an emitter
        return PSEUDORANGE.factor(m, cast(int, ek), _PLAIN)
    return FACTORS[m.kind](m, ek, _PLAIN)


def _linearised(
    factor: Any, values: gtsam.Values, dims: dict[int, int]
) -> tuple[list[int], np.ndarray, np.ndarray]:
    """A factor (or a graph of two) linearised: its non-offset keys, whitened A over them,
    and b, with any offset variable eliminated."""
    parts = (
        [factor.at(j) for j in range(factor.size())]
        if isinstance(factor, gtsam.NonlinearFactorGraph)
        else [factor]
    )
    blocks: list[tuple[list[int], np.ndarray, np.ndarray]] = []
    keys: list[int] = []
    for part in parts:
        jf = part.linearize(values)
        A, b = jf.jacobian()
        part_keys = [int(x) for x in jf.keys()]
        blocks.append((part_keys, np.asarray(A), np.asarray(b)))
        keys.extend(x for x in part_keys if x not in keys)
    offset = [k for k in keys if is_offset_key(k)]
    kept = [k for k in keys if not is_offset_key(k)]
    start: dict[int, int] = {}
    pos = 0
    for key in keys:
        start[key] = pos
        pos += dims[key]
    rows = sum(A.shape[0] for _, A, _ in blocks)
    full = np.zeros((rows, pos))
    b_all = np.zeros(rows)
    r0 = 0
    for block_keys, A, b in blocks:
        c0 = 0
        for key in block_keys:
            full[r0 : r0 + A.shape[0], start[key] : start[key] + dims[key]] = A[
                :, c0 : c0 + dims[key]
            ]
            c0 += dims[key]
        b_all[r0 : r0 + A.shape[0]] = b
        r0 += A.shape[0]
    keep_cols = np.concatenate([np.arange(start[key], start[key] + dims[key]) for key in kept])
    A_kept = full[:, keep_cols]
    if offset:  # project out the offset column(s): one row less per offset
        off_cols = np.concatenate([np.arange(start[o], start[o] + dims[o]) for o in offset])
        u, _, _ = np.linalg.svd(full[:, off_cols], full_matrices=True)
        complement = u[:, len(off_cols) :].T
        A_kept, b_all = complement @ A_kept, complement @ b_all
    return kept, A_kept, b_all
