"""Scenarios as plain nested dicts (what TOML or JSON holds), and back.

``scenario_to_dict`` gives a JSON-able dict mirroring the dataclasses (tuples become lists,
an infinite float becomes the string "inf"); ``scenario_from_dict`` rebuilds the scenario,
taking defaults for missing keys and refusing unknown ones, so a benchmark config or a
report can carry the exact scenario it ran::

    sc = scenario_from_dict(tomllib.load(f))   # in the CLI; the library never reads files
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import MISSING, fields, is_dataclass
from typing import Any

from rfgraph.errors import ConfigError

from .clocks import ClockSpec
from .scenario import (
    DroneSpec,
    EmitterField,
    NoiseSpec,
    Scenario,
    SensorRates,
    SensorSet,
    TrajectorySpec,
)
from .schedules import TeamSchedule

_NESTED: dict[str, type] = {
    "emitters": EmitterField,
    "rates": SensorRates,
    "noise": NoiseSpec,
    "sensors": SensorSet,
    "trajectory": TrajectorySpec,
    "clock": ClockSpec,
}


def _plain(value: Any) -> Any:
    if is_dataclass(value) and not isinstance(value, type):
        return {f.name: _plain(getattr(value, f.name)) for f in fields(value)}
    if isinstance(value, tuple | list):
        return [_plain(v) for v in value]
    if isinstance(value, float) and math.isinf(value):
        return "inf" if value > 0 else "-inf"
    return value


def scenario_to_dict(scenario: Scenario) -> dict[str, Any]:
    """A JSON-able nested dict of every field of ``scenario``."""
    return _plain(scenario)


def _build(kind: type, data: Any, where: str) -> Any:
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where} must be a table of fields, got {data!r}")
    known = {f.name: f for f in fields(kind)}
    unknown = sorted(set(data) - set(known))
    if unknown:
        raise ConfigError(f"{where}: unknown field(s) {', '.join(map(str, unknown))}")
    kwargs: dict[str, Any] = {}
    for name, value in data.items():
        kwargs[name] = _field_value(kind, name, value, f"{where}.{name}")
    missing = [n for n, f in known.items() if f.default is MISSING and n not in kwargs]
    if missing:
        raise ConfigError(f"{where}: missing field(s) {', '.join(missing)}")
    return kind(**kwargs)


def _field_value(kind: type, name: str, value: Any, where: str) -> Any:
    if name in _NESTED and kind in (Scenario, DroneSpec):
        if value is None and name == "clock":  # no clocks of their own (JSON null)
            return None
        return _build(_NESTED[name], value, where)
    if kind is Scenario and name == "schedule":  # optional: None keeps the simulator's own
        return None if value is None else _build(TeamSchedule, value, where)
    if kind is Scenario and name == "drones":
        if not isinstance(value, list | tuple):
            raise ConfigError(f"{where} must be a list of drone tables, got {value!r}")
        return tuple(_build(DroneSpec, d, f"{where}[{i}]") for i, d in enumerate(value))
    default = {f.name: f.default for f in fields(kind)}[name]
    if value in ("inf", "-inf") and isinstance(default, float):
        return float(value)
    if isinstance(value, list):
        return tuple(tuple(v) if isinstance(v, list) else v for v in value)
    return value


def scenario_from_dict(data: Mapping[str, Any]) -> Scenario:
    """Rebuild a :class:`Scenario` from a nested dict (missing keys take their defaults).

    Raises:
        ConfigError: unknown or missing fields, or bad values (the message names the field).
    """
    return _build(Scenario, data, "scenario")
