"""rfgraph.estimation.placement: placing an unknown emitter from its measurements, on scenes
with known truth.

Receivers are plain positions (keys 0..n-1), so each test controls the geometry exactly.
"""

from __future__ import annotations

import numpy as np
import pytest
from scenes import pose_of_positions, tdoa_between

import rfgraph.estimation.placement as init
from rfgraph.config import InitParams
from rfgraph.estimation.placement import place_emitter, worth_trying
from rfgraph.graph.kinds import MeasurementKind
from rfgraph.graph.measurement import Measurement
from rfgraph.model import EmitterPrior

EMITTER = np.array([420.0, -260.0, 12.0])


def _receivers(n: int, rng: np.random.Generator, spread_m: float = 150.0) -> np.ndarray:
    """n receiver positions on a loop with height variation (a team's flight)."""
    t = np.linspace(0.0, 2.0 * np.pi, n, endpoint=False)
    xyz = np.column_stack([spread_m * np.cos(t), spread_m * np.sin(1.3 * t), 30 + 5 * np.sin(t)])
    return xyz + rng.normal(0.0, 1.0, xyz.shape)


def _tdoa(p: np.ndarray, pairs, sigma_m: float, rng, emitter=EMITTER) -> list[Measurement]:
    return tdoa_between(p, pairs, sigma_m, rng, emitter)


def _ranges(p: np.ndarray, sigma_m: float, rng, emitter=EMITTER) -> list[Measurement]:
    return [
        Measurement(
            MeasurementKind.RANGE,
            float(i),
            {},
            (i,),
            "e",
            float(np.linalg.norm(emitter - q) + rng.normal(0, sigma_m)),
            sigma_m,
        )
        for i, q in enumerate(p)
    ]


def test_tdoa_placement_lands_near_the_truth_with_an_honest_sigma() -> None:
    rng = np.random.default_rng(3)
    p = _receivers(90, rng)
    pairs = [(i, (i + 30) % 90) for i in range(90)] + [(i, (i + 60) % 90) for i in range(90)]
    pl = place_emitter(_tdoa(p, pairs, 3.0, rng), pose_of_positions(p))
    assert pl.reason == "" and pl.position_m is not None
    err = np.linalg.norm(pl.position_m - EMITTER)
    assert err < 4.0 * pl.sigma_m  # the sigma covers the error
    assert err < 60.0  # and the fit is good enough for the smoother to start from


def test_range_only_placement() -> None:
    rng = np.random.default_rng(4)
    p = _receivers(40, rng)
    pl = place_emitter(_ranges(p, 1.0, rng), pose_of_positions(p))
    assert pl.position_m is not None
    assert np.linalg.norm(pl.position_m[:2] - EMITTER[:2]) < 10.0


def test_too_few_measurements_wait_and_say_so() -> None:
    rng = np.random.default_rng(5)
    p = _receivers(10, rng)
    meas = _tdoa(p, [(i, (i + 3) % 10) for i in range(5)], 3.0, rng)
    assert not worth_trying(meas, InitParams())
    pl = place_emitter(meas, pose_of_positions(p))
    assert pl.position_m is None and pl.reason.startswith("too few measurements (5 TDOA")


def test_mirror_geometry_is_ambiguous_unless_forced() -> None:
    """Receivers all at one height: the emitter and its mirror about that plane fit equally
    well, so the placement waits (or, forced at the end of a log, picks one of the two)."""
    rng = np.random.default_rng(6)
    p = _receivers(40, rng)
    p[:, 2] = 30.0
    emitter = np.array([300.0, 100.0, -40.0])
    mirror = np.array([300.0, 100.0, 100.0])
    pl = place_emitter(_ranges(p, 0.5, rng, emitter), pose_of_positions(p))
    assert pl.position_m is None
    assert "ambiguous" in pl.reason and pl.hypotheses >= 2
    forced = place_emitter(_ranges(p, 0.5, rng, emitter), pose_of_positions(p), force=True)
    assert forced.position_m is not None
    assert min(np.linalg.norm(forced.position_m - q) for q in (emitter, mirror)) < 10.0


def test_receivers_on_a_line_leave_the_emitter_unconstrained() -> None:
    """On a line, the emitter can be anywhere on a circle about it: refused, even forced."""
    rng = np.random.default_rng(9)
    x = np.linspace(-200.0, 200.0, 40)
    p = np.column_stack([x, np.zeros_like(x), np.full_like(x, 30.0)])
    emitter = np.array([100.0, 300.0, 30.0])
    for force in (False, True):
        pl = place_emitter(_ranges(p, 0.5, rng, emitter), pose_of_positions(p), force=force)
        assert pl.position_m is None and pl.reason == "geometry leaves the emitter unconstrained"


def test_a_full_prior_places_without_measurements() -> None:
    prior = EmitterPrior(0.0, "e", (1.0, 2.0, 3.0), (5.0, 5.0, 5.0))
    pl = place_emitter([], pose_of_positions(np.zeros((0, 3))), [prior])
    assert np.allclose(pl.position_m, [1.0, 2.0, 3.0]) and pl.sigma_m == 5.0


def test_a_partial_prior_fixes_its_axis() -> None:
    """Ranges from receivers at one height leave z's sign open; a prior on z alone fixes it."""
    rng = np.random.default_rng(7)
    p = _receivers(40, rng)
    p[:, 2] = 30.0
    emitter = np.array([300.0, 100.0, -40.0])
    prior = EmitterPrior(0.0, "e", (0.0, 0.0, -40.0), (None, None, 2.0))
    pl = place_emitter(_ranges(p, 0.5, rng, emitter), pose_of_positions(p), [prior])
    assert pl.position_m is not None
    assert abs(pl.position_m[2] + 40.0) < 5.0
    assert np.linalg.norm(pl.position_m - emitter) < 10.0


def test_early_stop_of_the_descent_keeps_the_minimum(monkeypatch: pytest.MonkeyPatch) -> None:
    """The descent stops once two steps change nothing; running every step finds the same
    placement."""
    rng = np.random.default_rng(8)
    p = _receivers(90, rng)
    meas = _tdoa(p, [(i, (i + 30) % 90) for i in range(90)], 3.0, rng)
    early = place_emitter(meas, pose_of_positions(p))
    monkeypatch.setattr(init, "DESCENT_RTOL", -np.inf)  # never counts as converged
    full = place_emitter(meas, pose_of_positions(p))
    assert early.position_m is not None and full.position_m is not None
    assert np.linalg.norm(early.position_m - full.position_m) < 1e-3 * early.sigma_m
    assert early.sigma_m == pytest.approx(full.sigma_m, rel=1e-3)


def test_a_refit_from_an_estimate_off_in_its_valley_or_on_its_mirror_finds_the_fit() -> None:
    """refit_emitter (the online re-check) descends from the estimate and from its mirror in
    the receivers' plane: from either it lands where the placement's multi-start lands."""
    rng = np.random.default_rng(3)
    p = _receivers(90, rng)
    pairs = [(i, (i + 30) % 90) for i in range(90)] + [(i, (i + 60) % 90) for i in range(90)]
    meas = _tdoa(p, pairs, 3.0, rng)
    placed = place_emitter(meas, pose_of_positions(p))
    assert placed.position_m is not None
    centre = p.mean(axis=0)
    along = (placed.position_m - centre) / np.linalg.norm(placed.position_m - centre)
    off = placed.position_m + 150.0 * along  # far out along the line of sight
    _, _, vt = np.linalg.svd(p - centre)
    n = vt[-1]
    mirror = placed.position_m - 2.0 * ((placed.position_m - centre) @ n) * n
    for start in (off, mirror):
        refit = init.refit_emitter(meas, pose_of_positions(p), [], start)
        assert refit.reason == ""
        assert np.linalg.norm(refit.position_m - placed.position_m) < 0.5 * placed.sigma_m
        assert refit.sigma_m == pytest.approx(placed.sigma_m, rel=0.05)
    assert init.refit_emitter([], pose_of_positions(p), [], off).position_m is None
