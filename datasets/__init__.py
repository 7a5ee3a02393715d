"""Scenario simulator: synthetic flights with known truth, written as v1 flight logs.

Build a :class:`Scenario` (or take a named :func:`preset`), :func:`simulate` it into
records plus the truth behind them, or write it straight to MCAP::

    from rfgraph.datasets import preset, simulate, write_scenario_log

    sc = preset("default", drones=5, duration_s=600, tdoa_sigma_s=5e-9, seed=1)
    flight = simulate(sc)                  # flight.records, flight.pose("d0", t), ...
    write_scenario_log(sc, "flight.mcap")  # the same records, as a v1 log
"""

from .config import scenario_from_dict, scenario_to_dict
from .misstate import misstated
from .presets import PRESETS, preset, preset_names
from .scenario import (
    DroneSpec,
    EmitterField,
    NoiseSpec,
    Scenario,
    SensorRates,
    SensorSet,
    TrajectorySpec,
    default_scenario,
    loop_team,
    vary,
)
from .schedules import TeamSchedule
from .simulate import (
    LateArrival,
    SimulatedFlight,
    simulate,
    write_flight,
    write_scenario_log,
)
from .trajectory import Trajectory

__all__ = [
    "PRESETS",
    "DroneSpec",
    "EmitterField",
    "LateArrival",
    "NoiseSpec",
    "Scenario",
    "SensorRates",
    "SensorSet",
    "SimulatedFlight",
    "TeamSchedule",
    "Trajectory",
    "TrajectorySpec",
    "default_scenario",
    "loop_team",
    "misstated",
    "preset",
    "preset_names",
    "scenario_from_dict",
    "scenario_to_dict",
    "simulate",
    "vary",
    "write_flight",
    "write_scenario_log",
]
