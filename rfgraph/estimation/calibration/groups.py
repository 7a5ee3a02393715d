"""Measurement groups of the noise calibration, and sigmas scaled per group.

A group is a family plus the ids that share one noise level: odometry translation and
rotation per drone, TDOA per receiver pair, ranges per drone-emitter link, peer ranges per
drone pair, altitude per drone. Its name (``"tdoa/d0-d1"``) is what the report, the
``noise.toml`` file and the simulator's misstated logs use. A scale is a factor on the
stated sigma (not the variance): ``sigma_used = scale * sigma_stated``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Mapping

from rfgraph.config import CALIBRATION_FAMILIES, OdometryParams
from rfgraph.errors import ConfigError
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Measurement
from rfgraph.model import Altitude, Odometry, Range, Record, Tdoa

FAMILIES = CALIBRATION_FAMILIES
"""The families a group can belong to (``[calibrate] groups`` names a subset)."""

ODOMETRY_TRANSLATION = "odometry_translation"
ODOMETRY_ROTATION = "odometry_rotation"
_FAMILY_PREFIXES = {
    "odometry": (ODOMETRY_TRANSLATION, ODOMETRY_ROTATION),
    "tdoa": ("tdoa",),
    "range": ("range",),
    "peer_range": ("peer_range",),
    "altitude": ("altitude",),
}


def _pair(a: str, b: str) -> str:
    return "-".join(sorted((a, b)))


def measurement_groups(m: Measurement) -> tuple[str | None, ...]:
    """The group of each whitened row of ``m``'s factor (None: not calibrated, e.g. priors).

    An odometry factor has six rows in GTSAM's Pose3 tangent order: rotation, then
    translation; a TDOA, range or altitude factor one (a pseudo-range TDOA's two rows become
    one once its offset is eliminated, :mod:`.rows`)."""
    ids = m.ids
    if m.kind == MeasurementKind.ODOMETRY:
        rot, trans = f"{ODOMETRY_ROTATION}/{ids['drone']}", f"{ODOMETRY_TRANSLATION}/{ids['drone']}"
        return (rot, rot, rot, trans, trans, trans)
    if m.kind == MeasurementKind.TDOA:
        return (f"tdoa/{_pair(ids['receiver_a'], ids['receiver_b'])}",)
    if m.kind == MeasurementKind.RANGE:
        return (f"range/{ids['drone']}-{ids['emitter']}",)
    if m.kind == MeasurementKind.PEER_RANGE:
        return (f"peer_range/{_pair(ids['drone'], ids['peer'])}",)
    if m.kind == MeasurementKind.ALTITUDE:
        return (f"altitude/{ids['drone']}",)
    return ()  # priors: their rows stay at scale 1 (the caller counts the rows itself)


def family_of(group: str) -> str:
    """The family (one of :data:`FAMILIES`) a group name belongs to."""
    prefix = group.split("/", 1)[0]
    for family, prefixes in _FAMILY_PREFIXES.items():
        if prefix in prefixes:
            return family
    raise ConfigError(f"calibration group {group!r} is of no known family ({', '.join(FAMILIES)})")


def _record_groups(r: Record) -> tuple[str, ...]:
    if isinstance(r, Tdoa):
        return (f"tdoa/{_pair(r.receiver_a, r.receiver_b)}",)
    if isinstance(r, Range):
        if r.emitter is not None:
            return (f"range/{r.drone}-{r.emitter}",)
        return (f"peer_range/{_pair(r.drone, r.peer or '')}",)
    if isinstance(r, Altitude):
        return (f"altitude/{r.drone}",)
    if isinstance(r, Odometry):
        return (f"{ODOMETRY_TRANSLATION}/{r.drone}", f"{ODOMETRY_ROTATION}/{r.drone}")
    return ()


def _factor(scales: Mapping[str, float], group: str) -> float:
    """The scale of a group: its own entry, else its prefix's (``"tdoa"`` for every pair)."""
    if group in scales:
        return scales[group]
    return scales.get(group.split("/", 1)[0], 1.0)


def check_scales(scales: Mapping[str, float], where: str) -> dict[str, float]:
    """``scales`` as a plain dict, each key a group or family prefix and each value a
    positive finite factor.

    Raises:
        ConfigError: a bad key or value (the message names it and ``where``).
    """
    out: dict[str, float] = {}
    for key, value in scales.items():
        if not isinstance(key, str) or not key:
            raise ConfigError(f"{where}: a scale needs a group name, got {key!r}")
        family_of(key)
        if (
            isinstance(value, bool)
            or not isinstance(value, int | float)
            or not (math.isfinite(value) and value > 0)
        ):
            raise ConfigError(f"{where}: scale of {key} must be a positive number, got {value!r}")
        out[key] = float(value)
    return out


def scale_records(
    records: Iterable[Record],
    scales: Mapping[str, float],
    odometry: OdometryParams | None = None,
) -> list[Record]:
    """The records with every stated sigma multiplied by its group's scale (the values are
    untouched). An Odometry message without sigmas gets the configured default (density x
    sqrt(dt) since the drone's previous message) times the scale, so a default-sigma drone can
    be scaled too. Records of groups without a scale, and every other record, pass as they
    are (the same objects).

    Args:
        records: records in stamp order (an odometry default needs the previous stamp).
        scales: group name or family prefix (``"tdoa"``, ``"odometry_translation"``) ->
            factor on the stated sigma.
        odometry: the odometry defaults (``SmootherParams.odometry``).
    """
    p = odometry or OdometryParams()
    last_stamp: dict[str, float] = {}
    out: list[Record] = []
    for r in records:
        groups = _record_groups(r)
        if not groups or not scales:
            out.append(r)
            continue
        if isinstance(r, Odometry):
            prev = last_stamp.get(r.drone)
            last_stamp[r.drone] = r.stamp
            out.append(_scaled_odometry(r, scales, p, None if prev is None else r.stamp - prev))
            continue
        k = _factor(scales, groups[0])
        if k == 1.0:
            out.append(r)
        elif isinstance(r, Tdoa):
            out.append(dataclasses.replace(r, sigma_s=r.sigma_s * k))
        elif isinstance(r, Range | Altitude):  # sigma in metres
            out.append(dataclasses.replace(r, sigma_m=r.sigma_m * k))
        else:  # pragma: no cover - every grouped record is handled above
            out.append(r)
    return out


def _scaled_odometry(
    r: Odometry, scales: Mapping[str, float], p: OdometryParams, dt_s: float | None
) -> Odometry:
    k_pos = _factor(scales, f"{ODOMETRY_TRANSLATION}/{r.drone}")
    k_rot = _factor(scales, f"{ODOMETRY_ROTATION}/{r.drone}")
    changes: dict[str, object] = {}
    dt = max(dt_s or 0.0, 0.0)
    if k_pos != 1.0 and (r.sigma_position_m is not None or dt_s is not None):
        sp = r.sigma_position_m or (p.position_density_m_per_sqrt_s * math.sqrt(dt),) * 3
        changes["sigma_position_m"] = tuple(max(k_pos * s, 1e-12) for s in sp)
    if k_rot != 1.0 and (r.sigma_rotation_rad is not None or dt_s is not None):
        sr = r.sigma_rotation_rad or (p.rotation_density_rad_per_sqrt_s * math.sqrt(dt),) * 3
        changes["sigma_rotation_rad"] = tuple(max(k_rot * s, 1e-12) for s in sr)
    return dataclasses.replace(r, **changes) if changes else r  # type: ignore[arg-type]
