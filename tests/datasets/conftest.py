"""Shared fixtures of the simulator tests: small flights, simulated once per session."""

from __future__ import annotations

from dataclasses import replace

import pytest

from rfgraph.datasets import NoiseSpec, Scenario, SensorSet, default_scenario, simulate

TINY = 1e-9
"""A sigma small enough that measurements equal their noise-free values to ~1e-9."""


def _noise_free(scenario: Scenario) -> Scenario:
    """The same scenario with every sigma tiny and every sensor on."""
    sigmas = {f: TINY for f in NoiseSpec.__dataclass_fields__ if f != "tdoa_noise_model"}
    sigmas["tdoa_sigma_s"] = 1e-18
    return replace(
        scenario,
        noise=NoiseSpec(**sigmas),
        sensors=SensorSet(emitter_ranges=True, emitter_priors="xyz"),
    )


@pytest.fixture(scope="session")
def noise_free():
    """A function: the same scenario with every sigma tiny and every sensor on."""
    return _noise_free


@pytest.fixture(scope="session")
def short_default() -> Scenario:
    """The default scenario, shortened to 40 s (drones reach their loops after ~20 s)."""
    return replace(default_scenario(), duration_s=40.0)


@pytest.fixture(scope="session")
def clean_flight(short_default):
    """A noise-free flight of the shortened default scenario, with every sensor on."""
    return simulate(_noise_free(short_default))
